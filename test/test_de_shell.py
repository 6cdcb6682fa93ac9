"""
``./de shell -c CMD`` runs CMD in the workspace's environment and exits with its status; any
other argument is refused in one line that shows the ``-c`` form. ``./de shell`` alone stays
interactive (it reads its commands from a terminal, here from stdin).
"""

import os
from pathlib import Path
import subprocess

ROOT = Path(__file__).resolve().parents[1]


def de_shell(*args, stdin=None):
    return subprocess.run([str(ROOT / 'de'), 'shell', *args], cwd=ROOT, input=stdin, text=True,
                          capture_output=True, env=os.environ.copy(), timeout=120)


def test_shell_c_prints_what_the_command_prints():
    out = de_shell('-c', 'echo ok')
    assert out.returncode == 0, out.stderr
    assert out.stdout == 'ok\n'


def test_shell_c_passes_the_exit_status_through():
    assert de_shell('-c', 'exit 7').returncode == 7
    assert de_shell('-c', 'false').returncode == 1


def test_shell_c_runs_in_the_workspace():
    """The installed executables and messages are there, as after ``./de shell``."""
    out = de_shell('-c', 'python -c "from de_interfaces.msg import Setpoint; print(Setpoint.ENERGY)"'
                         ' && install/de_hw_sim/lib/de_hw_sim/bench --help > /dev/null'
                         ' && echo "$AMENT_PREFIX_PATH"')
    assert out.returncode == 0, out.stderr
    energy, prefixes = out.stdout.splitlines()
    assert energy == '4'
    assert str(ROOT / 'install' / 'de_interfaces') in prefixes.split(':')


def test_other_arguments_are_refused_in_one_line():
    for args, shown in ((['ls', '-l'], "./de shell -c 'ls -l'"), (['-c'], './de shell -c '),
                        (['-c', ''], './de shell -c '), (['-c', 'ls', 'bags'], "-c 'ls bags'")):
        out = de_shell(*args)
        assert out.returncode == 2, (args, out.stderr)
        assert out.stdout == '', args
        lines = out.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith('[de] error: shell'), (args, out.stderr)
        assert shown in lines[0], (args, lines[0])


def test_shell_alone_is_interactive():
    out = de_shell(stdin='echo "prefixes $AMENT_PREFIX_PATH"\nexit 3\n')
    assert out.returncode == 3, out.stderr
    line, = [line for line in out.stdout.splitlines() if line.startswith('prefixes ')]
    assert str(ROOT / 'install' / 'de_interfaces') in line.split(' ', 1)[1].split(':')
