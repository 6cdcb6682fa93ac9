"""
The scenarios of 001_ecc4d4a109eb0710.txt (DE stack, EKF, sliding-mode control), by name.

Each runs the real node graph in lockstep: ``bench`` (stack on the flyback, 20 kHz),
``ekf_estimator`` (or ``feedback: sensor``), a controller, a setpoint source and, for load
steps, ``load_profile``; 1-sample blocks for the closed energy loops (Fig. 8-14), 1 ms blocks
for the estimator runs (Fig. 6-7). The choices where the paper is silent: docs/SCENARIOS.md.
"""

from __future__ import annotations

from typing import Callable

from de_bringup.scenarios.spec import Scenario
from de_bringup.scenarios.stack_energy import fig10_voltage_feedforward
from de_bringup.scenarios.stack_energy import fig8_energy_steps
from de_bringup.scenarios.stack_energy import fig9_energy_sweep
from de_bringup.scenarios.stack_estimation import fig6_voltage_steps
from de_bringup.scenarios.stack_estimation import fig7_load_step
from de_bringup.scenarios.stack_feedforward import fig11_strain_steps
from de_bringup.scenarios.stack_feedforward import fig12_strain_under_load
from de_bringup.scenarios.stack_feedforward import fig13_force_steps
from de_bringup.scenarios.stack_feedforward import fig14_force_under_strain_step
from de_bringup.scenarios.stack_rig import CONTROLLERS

SCENARIOS: dict[str, Callable[[], Scenario]] = {
    'stack_fig6': fig6_voltage_steps,
    'stack_fig7': fig7_load_step,
    'stack_fig7_zeta_low': lambda: fig7_load_step(zeta_high=1.0e-3),
    'stack_fig7_sensor': lambda: fig7_load_step(feedback='sensor'),
    'stack_fig7_charge_state': lambda: fig7_load_step(variant='charge_state'),
}
for _c in CONTROLLERS:
    for _f in ('sensor', 'ekf'):
        SCENARIOS[f'stack_fig8_{_c}_{_f}'] = (lambda c=_c, f=_f: fig8_energy_steps(c, f))
        SCENARIOS[f'stack_fig8_{_c}_{_f}_free'] = (lambda c=_c, f=_f: fig8_energy_steps(c, f,
                                                                           mechanics='free'))
        SCENARIOS[f'stack_fig9_{_c}_{_f}'] = (lambda c=_c, f=_f: fig9_energy_sweep(c, f))
        SCENARIOS[f'stack_fig13_{_c}_{_f}'] = (lambda c=_c, f=_f: fig13_force_steps(c, f))
SCENARIOS['stack_fig10_hysteresis'] = lambda: fig10_voltage_feedforward('hysteresis')
for _f in ('sensor', 'ekf'):
    SCENARIOS[f'stack_fig10_3pc_{_f}'] = (lambda f=_f: fig10_voltage_feedforward('3pc', f))
    SCENARIOS[f'stack_fig11_3pc_{_f}'] = (lambda f=_f: fig11_strain_steps(f))
    SCENARIOS[f'stack_fig12_3pc_{_f}'] = (lambda f=_f: fig12_strain_under_load(f))
    SCENARIOS[f'stack_fig14_3pc_{_f}'] = (lambda f=_f: fig14_force_under_strain_step(f))
# The stack paper's flagship closed loop, for the main job: self-sensing energy control
# (EKF + three-point SMC with adaptive peak current) on the energy steps of Fig. 8.
FLAGSHIP = ('stack_fig8_3pc_ekf',)
