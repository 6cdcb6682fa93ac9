"""
Did a run stay inside the hardware limits? Checked from its bag alone (no rclpy here).

The bench is recognised by its sample rate (1024 Hz: the tube on the HVA, 20 kHz: the stack on
the flyback converter; anything else, e.g. the RC reference load, is only checked for finite
values). The limits are the ones the benches and controllers enforce:

- tube/HVA: every commanded voltage within the actuator's 0-2 kV (000_5ecb031110125d4a.txt,
  Sec. III-C; ``pi_controller`` clamps there) and every measured terminal sample within the
  amplifier's +-5 kV range (``de_hw_sim.hva``);
- stack/flyback: the true field energy at or below the converter's cut-off U_c,diel,max
  (27 mJ, Fig. 4, ``de_hw_sim.flyback``) and the voltage across C_p at or below 3 kV.

The test suite runs :func:`check_bag` on every bag its tests recorded (root ``conftest.py``).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from de_bringup.bag_analysis import read_series
from de_bringup.bag_analysis import topic_summary

TUBE_RATE, STACK_RATE = 1024.0, 20000.0
TUBE_COMMAND_MAX = 2000.0  # V
HVA_RANGE = 5000.0  # V (+ monitor noise)
STACK_ENERGY_MAX = 27.0e-3  # J, U_c,diel,max: 1/2 6 nF (3 kV)^2
STACK_VOLTAGE_MAX = 3000.0  # V


def _max_abs(values: np.ndarray) -> float:
    return float(np.max(np.abs(values))) if values.size else 0.0


def check_bag(path: Path | str) -> list[str]:
    """The limit violations of one bag, one line each (empty: within limits)."""
    topics = {t for t, _, n in topic_summary(path) if n > 0}
    out: list[str] = []
    if '/voltage' not in topics:
        return out
    v = read_series(path, 'voltage', ['data', 'sample_rate'])
    if not np.isfinite(v['data']).all():
        out.append(f'{path}: non-finite terminal voltage samples')
    rate = float(v['sample_rate'][0]) if v['sample_rate'].size else math.nan
    if rate == TUBE_RATE:
        if _max_abs(v['data']) > HVA_RANGE * 1.001:
            out.append(f'{path}: terminal voltage {_max_abs(v["data"]):.1f} V beyond the HVA '
                       f'range {HVA_RANGE:g} V')
        if '/command' in topics:
            cmd = read_series(path, 'command', ['voltage', 'mode'])['voltage']
            if cmd.size and (cmd.max() > TUBE_COMMAND_MAX or cmd.min() < 0.0):
                out.append(f'{path}: command {cmd.min():.1f} .. {cmd.max():.1f} V outside the '
                           f'actuator\'s 0-{TUBE_COMMAND_MAX:g} V')
    elif rate == STACK_RATE and '/truth' in topics:
        truth = read_series(path, 'truth', ['energy', 'voltage_p'])
        if truth['energy'].size and truth['energy'].max() > STACK_ENERGY_MAX:
            out.append(f'{path}: field energy {truth["energy"].max() * 1e3:.3f} mJ beyond the '
                       f'cut-off {STACK_ENERGY_MAX * 1e3:g} mJ')
        if _max_abs(truth['voltage_p']) > STACK_VOLTAGE_MAX:
            out.append(f'{path}: voltage across C_p {_max_abs(truth["voltage_p"]):.1f} V beyond '
                       f'{STACK_VOLTAGE_MAX:g} V')
    return out
