"""The de_interfaces messages match DESIGN.md field for field: types, names, constants."""

from pathlib import Path
import re

import pytest

from de_bringup.bag.storage import interface_msg_dir

DESIGN = Path(__file__).resolve().parents[1].parent / 'shared' / 'DESIGN.md'


def fields(text):
    """(type, name[, constant value]) of every field line of a .msg text, comments dropped."""
    rows = []
    for line in text.splitlines():
        line = line.split('#', 1)[0].strip()
        if line:
            rows.append(tuple(re.split(r'\s+|=', line)))
    return rows


def contract_messages():
    text = DESIGN.read_text()
    block = text.split('## Messages', 1)[1].split('```', 2)[1]
    messages = {}
    for chunk in re.split(r'^# (\w+)\.msg.*$', block, flags=re.MULTILINE)[1:]:
        messages.setdefault('_name', []).append(chunk)
    names, bodies = messages['_name'][0::2], messages['_name'][1::2]
    return {name: fields(body) for name, body in zip(names, bodies)}


@pytest.mark.skipif(not DESIGN.exists(), reason='shared/DESIGN.md is not beside this checkout')
def test_messages_match_the_design_contract():
    contract = contract_messages()
    assert set(contract) == {'SampleBlock', 'CapacitanceEstimate', 'StrainEstimate', 'Setpoint',
                             'ActuatorCommand', 'BenchTruth'}
    msg_dir = interface_msg_dir()
    installed = {p.stem: fields(p.read_text()) for p in msg_dir.glob('*.msg')}
    assert installed == contract


def test_generated_python_types_carry_the_constants():
    from de_interfaces.msg import ActuatorCommand
    from de_interfaces.msg import Setpoint

    assert (Setpoint.DISPLACEMENT, Setpoint.STRAIN, Setpoint.VOLTAGE, Setpoint.FORCE,
            Setpoint.ENERGY) == (0, 1, 2, 3, 4)
    assert (ActuatorCommand.VOLTAGE, ActuatorCommand.POWER) == (0, 1)
