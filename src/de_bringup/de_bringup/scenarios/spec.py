"""What a named scenario is: its nodes, its duration, how its bag is judged (no rclpy here)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
import re
from typing import Callable

from de_bringup.graph.spec import NodeSpec

# The unit of every metric a scenario reports, by name. A numbered step, a load phase or a
# voltage level at the end of a name stands as ``_N`` or ``_kV`` (``settling_time_3`` ->
# ``settling_time_N``, ``recovery_time_on`` -> ``recovery_time_N``, ``strain_error_1.5kV`` ->
# ``strain_error_kV``): :func:`unit_of`. ``% strain``: a strain in percent (or a difference of
# two); ``%``: a relative error; ``1``: a number without a unit.
UNITS: dict[str, str] = {
    # every run
    'real_time_factor': '1',
    # tube: errors over the range, the calibrations
    'error_percent': '%', 'paper_reading_percent': '%', 'self_sensing_error_percent': '%',
    'fit_error_percent': '%', 'blocks_fitted': 'blocks', 'capacitance_min_pF': 'pF',
    'capacitance_max_pF': 'pF', 'displacement_range_mm': 'mm', 'time_constant_N_s': 's',
    # stack: energy, switching, timing
    'energy_std': 'mJ', 'energy_std_estimate': 'mJ', 'energy_mean_error': 'mJ',
    'switching_frequency': 'Hz', 'switching_frequency_run': 'Hz', 'switching_reduction': '%',
    'switching_reduction_2pc8': '%', 'settling_time_N': 'ms', 'rise_time_N': 'ms',
    'recovery_time': 'ms', 'recovery_time_N': 'ms', 'blocks_unanswered': 'blocks',
    'cutoff_frequency': 'Hz', 'gain_low_frequency': 'dB', 'gain_peak': 'dB',
    # stack: voltage (Fig. 10)
    'voltage_mean_error': 'V', 'voltage_std': 'V', 'voltage_ripple': 'V',
    'voltage_threshold': 'V', 'voltage_overshoot': 'V',
    # stack: strain and its estimate
    'strain_max': '% strain', 'strain_kV': '% strain', 'strain_estimate_kV': '% strain',
    'strain_error_kV': '%', 'strain_error_max': '%', 'strain_unloaded': '% strain',
    'strain_loaded': '% strain', 'strain_error_unloaded': '%', 'strain_error_loaded': '%',
    'strain_error_released': '%', 'strain_initial': '% strain', 'strain_error_N': '% strain',
    'strain_ripple_N': '% strain', 'deviation_N': '% strain', 'strain_estimate_mean': '% strain',
    'strain_after': '% strain', 'strain_estimate_after': '% strain',
    # stack: force and the load estimate
    'force_rise_time': 'ms', 'force_fall_time': 'ms', 'force_error_transient': '%',
    'force_error_transient_release': '%', 'force_loaded': 'N', 'force_estimate_loaded': 'N',
    'force_error_loaded': '%', 'load_estimate': 'N', 'force_std': 'N', 'force_mean_error': 'N',
    'force_estimate_mean': 'N', 'force_before': 'N', 'force_dip': 'N', 'force_error_after': 'N',
    # cross: the stack EKF's model fitted to the tube
    'model_error_percent': '%', 'finite_blocks_percent': '%', 'capacitance_fit_error_ppm': 'ppm',
    'c_p0_pF': 'pF', 'kappa': '1', 'youngs_modulus_kPa': 'kPa', 'eta_e_kPa_s': 'kPa s',
    'e1_kPa': 'kPa', 'eta1_kPa_s': 'kPa s', 'mass_g': 'g', 'tau_p_s': 's',
    # smoke: blocks in order, the RC current
    'blocks_expected': 'blocks', 'voltage_blocks': 'blocks', 'current_blocks': 'blocks',
    'truth_blocks': 'blocks', 'command_blocks': 'blocks', 'voltage_faults': 'blocks',
    'current_faults': 'blocks', 'truth_faults': 'blocks', 'command_faults': 'blocks',
    'samples': 'samples', 'max_rel_current_error': '1',
    # the tube bench identified from Table II (de_identify)
    'creep_modulus': 'Pa', 'axial_viscosity': 'Pa s', 'hoop_viscosity': 'Pa s',
}
_LEVEL = re.compile(r'_\d+(?:\.\d+)?kV$')
_STEP = re.compile(r'_(?:\d+|on|off)(?=_|$)')
# A check whose bounds reach further than this factor from the paper's number says why.
LOOSE_FACTOR = 2.0


def number_order(name: str) -> list:
    """A sort key that orders the numbers in names by value (``fig7`` before ``fig10``)."""
    parts = re.split(r'(\d+(?:\.\d+)?)', name)  # text, number, text, ...
    return [float(part) if k % 2 else part for k, part in enumerate(parts)]


def unit_of(metric: str) -> str:
    """The unit of ``metric`` (:data:`UNITS`), '' for a name it does not know."""
    if metric in UNITS:
        return UNITS[metric]
    return UNITS.get(_STEP.sub('_N', _LEVEL.sub('_kV', metric)), '')


@dataclasses.dataclass(frozen=True)
class Check:
    """
    A pass/fail rule on one metric: ``low <= value <= high``; ``why``: the reason, where its
    bounds reach further than :data:`LOOSE_FACTOR` from the paper's number.
    """

    metric: str
    low: float = -math.inf
    high: float = math.inf
    why: str = ''

    def passes(self, value: float) -> bool:
        return self.low <= value <= self.high

    def describe(self) -> str:
        if self.low == self.high:
            return f'= {self.low:g}'
        if self.low == -math.inf:
            return f'<= {self.high:g}'
        if self.high == math.inf:
            return f'>= {self.low:g}'
        return f'{self.low:g} .. {self.high:g}'

    def reach(self, paper: float | None) -> float:
        """How many times the paper's (positive) number the bounds reach from it (NaN: none)."""
        if paper is None or not paper > 0.0:
            return math.nan
        factors = [self.high / paper if math.isfinite(self.high) else math.nan,
                   paper / self.low if self.low > 0.0 else math.nan]
        factors = [f for f in factors if not math.isnan(f)]
        return max(factors) if factors else math.nan

    def loose(self, paper: float | None) -> bool:
        """Whether the bounds reach further than :data:`LOOSE_FACTOR` from ``paper``."""
        return self.reach(paper) > LOOSE_FACTOR

    def note(self, paper: float | None) -> str:
        """What a table says under a loose check ('' for one that is not loose)."""
        if not self.loose(paper):
            return ''
        return (f'the check is {self.reach(paper):.2g} x the paper\'s number: '
                f'{self.why or "(no reason given)"}')


class Notes:
    """The numbered notes under one table: ``mark(text)`` gives ``' [n]'`` ('' for no text)."""

    def __init__(self) -> None:
        self.texts: list[str] = []

    def mark(self, text: str) -> str:
        if not text:
            return ''
        if text not in self.texts:
            self.texts.append(text)
        return f' [{self.texts.index(text) + 1}]'

    def lines(self, prefix: str = '') -> list[str]:
        """``[n] text`` per note, each after ``prefix`` (a markdown list: ``'- '``)."""
        return [f'{prefix}[{n}] {text}' for n, text in enumerate(self.texts, start=1)]


@dataclasses.dataclass(frozen=True)
class Scenario:
    """
    A named run: nodes, ``duration`` (s sim time), ``evaluate`` (bag -> metrics), ``checks``, the
    ``paper``'s numbers (``paper_note``: what the paper says where it gives none), the nodes
    ``calibrated`` from ``calibration.yaml``.
    """

    name: str
    description: str
    nodes: tuple[NodeSpec, ...]
    duration: float
    evaluate: Callable[[Path], dict[str, float]]
    checks: tuple[Check, ...] = ()
    paper: dict[str, float] = dataclasses.field(default_factory=dict)
    calibrated: tuple[str, ...] = ()
    calibration: str = ''
    paper_note: str = ''
