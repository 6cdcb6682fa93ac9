"""The bench models' value checks: what passes, what is refused, and the message naming it."""

import dataclasses
import math

import numpy as np
import pytest

from de_hw_sim.bench_model import BenchModelError
from de_hw_sim.checks import check_block_inputs
from de_hw_sim.checks import require_count
from de_hw_sim.checks import require_non_negative
from de_hw_sim.checks import require_positive
from de_hw_sim.checks import require_positive_fields
from de_hw_sim.lockstep import LockstepError


@pytest.mark.parametrize('value', [0.0, -1.0, math.nan, math.inf, '1.0', None])
def test_require_positive_refuses_naming_owner_field_and_unit(value):
    with pytest.raises(BenchModelError, match=r'Owner\.rate must be finite and > 0 Hz, got'):
        require_positive('Owner', 'rate', value, 'Hz')


@pytest.mark.parametrize('value', [1e-300, 2, np.float64(3.0)])
def test_require_positive_passes_positive_numbers(value):
    require_positive('Owner', 'rate', value)


def test_require_non_negative_takes_zero_and_refuses_below():
    require_non_negative('Owner', 'noise', 0.0)
    with pytest.raises(BenchModelError, match=r'Owner\.noise must be finite and >= 0 V'):
        require_non_negative('Owner', 'noise', -1e-12, 'V')


@pytest.mark.parametrize('value', [True, 1.0, 0, '3'])
def test_require_count_refuses_bools_floats_and_too_small(value):
    with pytest.raises(BenchModelError, match=r'Owner\.n must be an integer >= 1'):
        require_count('Owner', 'n', value, 1)


def test_the_callers_error_class_is_raised():
    with pytest.raises(LockstepError):
        require_count('Clock', 'block_size', 0, 1, error=LockstepError)


def test_every_field_of_a_config_is_checked_and_the_first_bad_one_named():
    @dataclasses.dataclass(frozen=True)
    class Config:
        a: float = 1.0
        b: float = 2.0

    require_positive_fields(Config())
    with pytest.raises(BenchModelError, match=r'Config\.b must be finite and > 0, got -2.0'):
        require_positive_fields(Config(b=-2.0))


@pytest.mark.parametrize(('n', 'load', 'match'), [
    (0, 0.0, 'n_samples must be an integer >= 1, got 0'),
    (True, 0.0, 'n_samples must be an integer >= 1, got True'),
    (8, 2.0, r"load_force must be finite and within -1 .. 1 N \(the toy model's range\)"),
    (8, math.nan, 'load_force must be finite'),
])
def test_block_inputs_are_refused_before_a_model_runs(n, load, match):
    with pytest.raises(BenchModelError, match=match):
        check_block_inputs('toy', n, load, (-1.0, 1.0))


def test_block_inputs_inside_the_range_pass():
    check_block_inputs('toy', np.int64(8), 1.0, (-1.0, 1.0))
