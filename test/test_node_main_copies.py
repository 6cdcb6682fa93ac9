"""The two copies of node_main (bench side, estimator/controller side) stay identical."""

from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / 'src'


def test_node_main_copies_are_identical():
    bench = (SRC / 'de_hw_sim' / 'de_hw_sim' / 'node_main.py').read_text()
    estimators = (SRC / 'de_self_sensing' / 'de_self_sensing' / 'node_main.py').read_text()
    assert bench == estimators, 'edit both copies of node_main.py (see its docstring)'
