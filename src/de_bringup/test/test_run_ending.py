"""
The runner's end of a run: every composed node that can command the safe output is asked
for it (a failing one named, the others still asked), and the executor is spun so that the
commands leave before the nodes are destroyed.
"""

from de_bringup.graph.ending import command_safe_outputs


class Controller:
    def __init__(self, name, fails=False):
        self.name, self.fails, self.reasons = name, fails, []

    def get_name(self):
        return self.name

    def command_safe_output(self, reason):
        self.reasons.append(reason)
        if self.fails:
            raise RuntimeError('publisher gone')
        return True


class Estimator:
    def get_name(self):
        return 'fft_estimator'


def test_every_node_that_can_go_safe_is_asked_once_and_a_failure_stops_no_other():
    broken, good = Controller('pi_controller', fails=True), Controller('constant_command')
    spins, lines = [], []
    asked = command_safe_outputs([Estimator(), broken, good], 'run interrupted',
                                 lambda: spins.append(1), lines.append)
    assert asked == 2
    assert broken.reasons == ['run interrupted'] and good.reasons == ['run interrupted']
    assert lines == ['warning: pi_controller: the safe command failed: publisher gone']
    assert spins  # the commands are sent before the nodes go


def test_without_a_controller_nothing_is_asked_and_nothing_waits():
    spins = []
    assert command_safe_outputs([Estimator()], 'run complete', lambda: spins.append(1),
                                print) == 0
    assert spins == []
