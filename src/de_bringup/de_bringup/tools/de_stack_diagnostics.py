"""
``de_stack_diagnostics``: the stack measurements docs/STACK.md quotes.

* ``fig8 BAGS``: per Fig. 8 bag (``BAGS/stack_fig8_*``), over the paper's 50-60 ms window: the
  true energy's spread, the error of the energy fed back, the energy one 50 us decision moves
  against the packet ``Delta U_max = L_m I_m,max^2 / 2`` (stack Eq. 5), the switching
  frequency and the three-point hysteresis ``delta_S = 4 Delta U_max`` (stack Eq. 39).
* ``fig7``: the loaded strain-error budget of Fig. 7 on the ROS-free replica
  (:mod:`de_bringup.replica.stack_budget`); ``--seeds N``: the filter variants over N seeds.
"""

from __future__ import annotations

import argparse
from pathlib import Path
import sys

from de_controllers.smc import SlidingModeController
from de_controllers.smc import SmcConfig
from de_hw_sim.flyback import FlybackConfig
import numpy as np

from de_bringup.analysis import stack as sa
from de_rosbag.reader import read_topics
from de_bringup.replica import stack_budget as sb
from de_bringup.tools.cli import command_parser

FIG8_WINDOW = (0.05, 0.06)  # s, Section 5.3
FIG8_RUNS = tuple(f'stack_fig8_{c}_{f}' for f in ('sensor', 'ekf') for c in ('2pc8', '2pc4', '3pc'))
PEAK_CURRENT = {'2pc8': 8.0, '2pc4': 4.0, '3pc': 4.0}  # A in the window (3PC: its 4 A minimum)


def fig8_row(bag: Path) -> dict[str, float]:
    """
    The Fig. 8 window of one run: ``energy_std`` (true energy, mJ), the fed-back energy's
    error (uJ) ``feedback_std`` / ``feedback_p2p`` / ``feedback_mean``,
    ``energy_per_sample`` (uJ) and ``switching_frequency`` (Hz).
    """
    run = sa.read_run(bag)
    spread = sa.energy_spread(run, *FIG8_WINDOW)
    error = sa.estimate_error_stats(run, 'energy', *FIG8_WINDOW)
    return {'energy_std': spread['energy_std'], 'feedback_std': error['std'] * 1e6,
            'feedback_p2p': error['p2p'] * 1e6, 'feedback_mean': error['mean'] * 1e6,
            'energy_per_sample': sa.energy_per_sample(run, *FIG8_WINDOW) * 1e6,
            'switching_frequency': sa.switching_frequency(run, *FIG8_WINDOW)}


def switching_function_noise(bag: Path) -> dict[str, float]:
    """
    The SMC's switching function (stack Eq. 27) in the Fig. 8 window from the recorded estimate
    against the truth's, uJ: ``s_max``, ``s_mean``, ``s_noise_std`` and ``s_noise_p2p``.
    """
    run = sa.read_run(bag)
    rate = read_topics(bag, {'/strain': ['strain_rate']})['/strain']
    smc = SlidingModeController(SmcConfig())
    t = run.truth['t']
    w = (t >= FIG8_WINDOW[0] - 1e-12) & (t <= FIG8_WINDOW[1] + 1e-12)
    k = np.clip(np.searchsorted(run.estimate['t'], t[w] - 1e-9), 0, run.estimate['t'].size - 1)
    target = sa.setpoint_at(run, t[w])
    s_hat = np.array([smc.switching_function(u - u_ref, e, r) for u, u_ref, e, r in zip(
        run.estimate['energy'][k], target, run.estimate['strain'][k],
        np.nan_to_num(rate['strain_rate'][k]))])
    s_true = np.array([smc.switching_function(u - u_ref, e) for u, u_ref, e in zip(
        run.truth['energy'][w], target, run.truth['strain'][w])])
    noise = s_hat - s_true
    return {'s_max': float(np.max(np.abs(s_hat))) * 1e6, 's_mean': float(np.mean(s_hat)) * 1e6,
            's_noise_std': float(np.std(noise)) * 1e6,
            's_noise_p2p': float(np.ptp(noise)) * 1e6}


def hysteresis(peak_current: float) -> float:
    """The three-point control's delta_S at ``peak_current`` with the defaults, uJ."""
    cfg = SmcConfig()
    return cfg.hysteresis_increments * 0.5 * cfg.magnetizing_inductance * peak_current ** 2 * 1e6


def fig8(bags: Path) -> int:
    packet = FlybackConfig().packet_energy
    print(f'Fig. 8 window {FIG8_WINDOW[0] * 1e3:g}-{FIG8_WINDOW[1] * 1e3:g} ms; flyback packet '
          f'Delta U_max {packet(4.0) * 1e6:.0f} uJ at 4 A, {packet(8.0) * 1e6:.0f} uJ at 8 A; '
          f'3PC hysteresis delta_S {hysteresis(4.0):.0f} uJ at 4 A (S must leave +-delta_S '
          'to restart the converter after it idled)')
    print(f'{"run":<26}{"energy std":>11}{"fed-back error std":>20}{"p2p":>7}{"mean":>7}'
          f'{"dU per sample":>15}{"switching":>11}{"max |S|":>9}{"mean S":>8}{"S noise std":>13}{"p2p":>7}')
    print(f'{"":<26}{"mJ":>11}{"uJ":>20}{"uJ":>7}{"uJ":>7}{"uJ":>15}{"Hz":>11}{"uJ":>9}'
          f'{"uJ":>8}{"uJ":>13}{"uJ":>7}')
    missing = 0
    for name in FIG8_RUNS:
        if not (bags / name).is_dir():
            print(f'{name:<26}no bag in {bags}')
            missing += 1
            continue
        r = {**fig8_row(bags / name), **switching_function_noise(bags / name)}
        print(f'{name:<26}{r["energy_std"]:>11.4f}{r["feedback_std"]:>20.2f}'
              f'{r["feedback_p2p"]:>7.1f}{r["feedback_mean"]:>7.1f}'
              f'{r["energy_per_sample"]:>15.1f}{r["switching_frequency"]:>11.0f}'
              f'{r["s_max"]:>9.1f}{r["s_mean"]:>8.1f}{r["s_noise_std"]:>13.2f}{r["s_noise_p2p"]:>7.1f}')
    return 1 if missing == len(FIG8_RUNS) else 0


def fig7(seed: int) -> int:
    t1 = sb.table1_loaded_strain()
    print(f"Table 1 static model at 2200 V: {t1['unloaded']:.3f} % unloaded, "
          f"{t1['loaded']:.3f} % under 2 N tension; 1.1 % (the paper's Fig. 7) would need "
          f"{t1['load_for_1.1']:.3f} N")
    t0, t1w = sb.loaded_window()
    print(f'loaded window {t0:g}-{t1w:g} s, seed {seed}; strain error = mean |eps_hat - '
          'eps_laser| / mean eps_laser; bias, spread and charge error: budget_row')
    print(f'{"case":<46}{"strain %":>9}{"estimate %":>11}{"error %":>9}{"bias %":>8}'
          f'{"spread %":>10}{"charge err %":>14}{"force err %":>13}{"unloaded err %":>16}')
    for case in sb.CASES:
        row = sb.budget_row(sb.run_fig7(case, seed=seed))
        print(f'{case.name:<46}{row["strain_loaded"]:>9.4f}'
              f'{row["strain_estimate_loaded"]:>11.4f}{row["strain_error_loaded"]:>9.3f}'
              f'{row["strain_bias_loaded"]:>8.3f}{row["strain_spread_loaded"]:>10.3f}'
              f'{row["charge_error_loaded"]:>14.4f}{row["force_error_loaded"]:>13.3f}'
              f'{row["strain_error_unloaded"]:>16.3f}', flush=True)
    return 0


def fig7_seeds(seeds: int) -> int:
    print(f'seeds 0-{seeds - 1}, mean / max in %: loaded (0.5-0.6 s) and unloaded (0.2-0.3 s) '
          'strain error of stack_fig7, its loaded force error, and the Fig. 6 no-load error '
          '(stack_fig6, largest of the three steps)')
    print(f'{"case":<46}{"loaded":>14}{"unloaded":>14}{"force":>14}{"Fig. 6":>14}')
    for case in sb.SEED_CASES:
        rows = [sb.budget_row(sb.run_fig7(case, seed=s)) for s in range(seeds)]
        fig6 = [sb.fig6_error(case, seed=s) for s in range(seeds)]
        cells = [[abs(r[key]) for r in rows] for key in (
            'strain_error_loaded', 'strain_error_unloaded', 'force_error_loaded')] + [fig6]
        print(f'{case.name:<46}' + ''.join(f'{np.mean(c):>8.2f} /{np.max(c):>5.2f}'
                                           for c in cells), flush=True)
    return 0


def build_arg_parser() -> argparse.ArgumentParser:
    parser = command_parser(
        'de_stack_diagnostics',
        'The stack measurements of docs/STACK.md: the Fig. 8 feedback noise '
        'against the packet and the hysteresis (from bags), the Fig. 7 loaded '
        'strain-error budget (ROS-free replica, a few seconds).')
    sub = parser.add_subparsers(dest='what', required=True)
    p8 = sub.add_parser('fig8', help='the Fig. 8 window of the stack_fig8_* bags in BAGS')
    p8.add_argument('bags', type=Path, help='directory holding the bags, one per scenario '
                                            'name (e.g. bags/reproduce_DATE_TIME)')
    p7 = sub.add_parser('fig7', help='the Fig. 7 loaded strain-error budget')
    p7.add_argument('--seed', type=int, default=0, help="the bench's noise seed "
                                                        '(stack_fig7: 0)')
    p7.add_argument('--seeds', type=int, default=0, metavar='N',
                    help='instead: mean and max over seeds 0..N-1 of the paper filter and '
                         'the variants (about 1 min per seed)')
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_arg_parser().parse_args(argv)
    if args.what == 'fig8':
        return fig8(args.bags)
    return fig7_seeds(args.seeds) if args.seeds > 0 else fig7(args.seed)


if __name__ == '__main__':
    sys.exit(main())
