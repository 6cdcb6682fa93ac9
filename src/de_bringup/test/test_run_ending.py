"""
The runner's end of a run: every composed node that can command the safe output is asked
for it (a failing one named, the others still asked), and the executor is spun so that the
commands leave before the nodes are destroyed; a real-time rig process whose loop fell back
completed, and makes its parent exit 3.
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


def test_rig_processes_exit_3_when_a_real_time_rig_fell_back_and_none_failed():
    from types import SimpleNamespace

    from de_bringup.graph.rig_processes import _report
    from de_bringup.graph.rig_processes import _Rig

    def rig(k, code, error=''):
        return _Rig(name=f'rig{k}', domain=60 + k, proc=SimpleNamespace(returncode=code),
                    readers=[], end=10.0 + k, wall=3.0, error=error)

    specs = [SimpleNamespace(duration=3.0, bag=None)] * 3
    fell = 'de_run: the real-time loop fell back: 2 watchdog trip(s) (exit 3; ...)'
    for rigs, status in (([rig(1, 0), rig(2, 3, fell), rig(3, 0)], 3),
                         ([rig(1, 0), rig(2, 3, fell), rig(3, 1, 'de_run: error: x')], 1),
                         ([rig(1, 0), rig(2, 0), rig(3, 0)], 0)):
        out, err = [], []
        assert _report(rigs, specs, False, out.append, err.append) == status
        if status:
            assert ('de_run: rig2 (ROS_DOMAIN_ID 62): the real-time loop fell back: 2 watchdog '
                    'trip(s) (exit 3; ...)') in err
        # a rig that fell back ran to its end: it counts among those that completed
        assert out and out[0].startswith(f'de_run: {3 if status != 1 else 2} rigs x 3 s sim')
