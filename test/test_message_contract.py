"""
The de_interfaces messages match docs/CONTRACT.md field for field (types, names, constants,
order), on every clone; and ../shared/DESIGN.md too, when that design card is beside the
checkout (``DE_SHARED_DIR`` names another folder for it).
"""

import os
from pathlib import Path
import re

import pytest

from de_rosbag.typestore import interface_msg_dir
from de_node_common.topics import CONTRACT as CONTRACT_TOPICS

ROOT = Path(__file__).resolve().parents[1]
CONTRACT = ROOT / 'docs' / 'CONTRACT.md'
DESIGN = Path(os.environ.get('DE_SHARED_DIR', ROOT.parent / 'shared')) / 'DESIGN.md'
MESSAGES = {'SampleBlock', 'CapacitanceEstimate', 'StrainEstimate', 'Setpoint',
            'ActuatorCommand', 'BenchTruth'}


def fields(text):
    """(type, name[, constant value]) of every field line of a .msg text, comments dropped."""
    rows = []
    for line in text.splitlines():
        line = line.split('#', 1)[0].strip()
        if line:
            rows.append(tuple(re.split(r'\s+|=', line)))
    return rows


def installed_messages():
    return {p.stem: fields(p.read_text()) for p in interface_msg_dir().glob('*.msg')}


def contract_page_messages():
    """Message -> fields of its table in docs/CONTRACT.md (``NAME=VALUE`` rows: constants)."""
    text = CONTRACT.read_text().split('\n## Messages', 1)[1]
    messages = {}
    for chunk in re.split(r'^### ', text, flags=re.MULTILINE)[1:]:
        name, body = chunk.split('\n', 1)
        rows = re.findall(r'^\| `([\w=-]+)` \| `([\w/\[\]]+)` \|', body, flags=re.MULTILINE)
        messages[name.strip()] = [(kind, *re.split('=', field)) for field, kind in rows]
    return messages


def design_messages():
    block = DESIGN.read_text().split('## Messages', 1)[1].split('```', 2)[1]
    parts = re.split(r'^# (\w+)\.msg.*$', block, flags=re.MULTILINE)[1:]
    return {name: fields(body) for name, body in zip(parts[0::2], parts[1::2])}


def test_messages_match_the_contract_page():
    page = contract_page_messages()
    assert set(page) == MESSAGES
    assert installed_messages() == page


def test_the_contract_page_names_every_topic():
    table = CONTRACT.read_text().split('## Topics', 1)[1].split('\n## ', 1)[0]
    listed = set(re.findall(r'^\| `([\w/~]+)` \|', table, flags=re.MULTILINE))
    assert set(CONTRACT_TOPICS) <= listed, set(CONTRACT_TOPICS) - listed


def test_the_page_check_would_see_a_changed_field():
    """The parser reads types and constants, so a changed unit type or value is caught."""
    page = contract_page_messages()
    assert ('uint8', 'ENERGY', '4') in page['Setpoint']
    assert ('float64[]', 'covariance') in page['StrainEstimate']
    assert ('std_msgs/Header', 'header') == page['SampleBlock'][0]


@pytest.mark.skipif(not DESIGN.exists(), reason=f'{DESIGN} is not there (DE_SHARED_DIR)')
def test_messages_match_the_design_card():
    design = design_messages()
    assert set(design) == MESSAGES
    assert installed_messages() == design


def test_generated_python_types_carry_the_constants():
    from de_interfaces.msg import ActuatorCommand
    from de_interfaces.msg import Setpoint

    assert (Setpoint.DISPLACEMENT, Setpoint.STRAIN, Setpoint.VOLTAGE, Setpoint.FORCE,
            Setpoint.ENERGY) == (0, 1, 2, 3, 4)
    assert (ActuatorCommand.VOLTAGE, ActuatorCommand.POWER) == (0, 1)
