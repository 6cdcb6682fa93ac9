"""docs/NODES.md is what the nodes declare: every parameter of every node executable."""

from pathlib import Path
import re

import pytest

from de_bringup.tools.de_docs import NODES
from de_bringup.tools.de_docs import nodes_page
from de_bringup.tools.de_docs import VARIANTS

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / 'docs' / 'NODES.md'


@pytest.fixture(scope='module')
def generated():
    return nodes_page()


def node_executables() -> set[str]:
    """The console scripts of every package that are nodes (the tools are named de_*)."""
    names = set()
    for setup in (ROOT / 'src').glob('*/setup.cfg'):
        names |= set(re.findall(r"^\s+(\w+) = [\w.]+:main$", setup.read_text(), re.M))
    return {name for name in names if not name.startswith('de_')}


def test_every_node_executable_is_on_the_page():
    assert {name for name, _, _ in NODES} == node_executables()


def test_the_page_lists_every_declared_parameter(ros_context):
    from de_bringup.tools.de_docs import build_node

    text = PAGE.read_text()
    for name, _, target in NODES:
        section = text.split(f'## `{name}`', 1)[1].split('\n## ', 1)[0]
        for overrides in VARIANTS.get(name, ({},)):
            node = build_node(target, ros_context, overrides)
            try:
                declared = set(node.list_parameters([], 0).names)
            finally:
                node.destroy_node()
            missing = sorted(p for p in declared
                             if f'| `{p}` |' not in section and f'- `{p}`:' not in text)
            assert not missing, f'docs/NODES.md lacks {name} {overrides} {missing}: ./de docs'


def test_the_page_is_the_generated_one(generated):
    assert PAGE.read_text() == generated, 'docs/NODES.md differs from the nodes: ./de docs'


def test_the_bench_entry_carries_units_ranges_and_its_ratings(generated):
    bench = generated.split('## `bench`', 1)[1].split('\n## ', 1)[0]
    assert '| `sample_rate` | double | `1024.0` | 1 .. 1e+07 | yes | sample rate, Hz |' in bench
    assert '`current_sampling`' in bench  # the hand-written README table lacked it
    # the rating depends on the model pair: 5 kV rc/ideal, 2 kV tube/hva, 3 kV and 27 mJ stack
    assert bench.count('`rated_voltage`') == 3
    assert '`rated_energy`' in bench.split('`transducer:=stack`', 1)[1]


def test_the_module_list_of_the_layout_page_is_the_code_s():
    from de_bringup.tools.de_docs import LAYOUT
    from de_bringup.tools.de_docs import layout_page

    page = (ROOT / LAYOUT).read_text()
    stale = 'docs/LAYOUT.md module list is stale: ./de docs'
    assert page == layout_page(page, ROOT / 'src'), stale
    for module in ('de_node_common/', 'block_pairing.py', 'graph/runner.py', 'de_rosbag/'):
        assert module in page.split('## Every module', 1)[1]
