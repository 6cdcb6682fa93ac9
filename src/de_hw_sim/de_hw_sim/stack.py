"""
The DE stack's readable integrators (Hoffstadt & Maas 2019), sample by sample, and its drive.

:class:`StackIntegrator` advances the free stack (RK4 of stack Eq. 2-4, 6, 10, 13, 21),
:class:`HeldStackIntegrator` the stack held by the drive of Fig. 5 (:class:`DriveConfig`). State
``[eps, eps_dot, eps_1, q_p]`` in 1, 1/s, 1, C; ``i_p`` (A) is held over each sample. Equations:
:mod:`de_models.stack_sample`; the plain-Python reference of :mod:`de_hw_sim.stack_kernel`.
"""

from __future__ import annotations

import dataclasses
import math

from de_models import stack
from de_models import stack_sample as ss
from de_models.stack import StackParameters
import numpy as np
from numpy.typing import NDArray

from de_hw_sim.bench_model import BenchModelError
from de_hw_sim.checks import require_count
from de_hw_sim.checks import require_positive

# Strain range inside which the model is integrated; beyond it the neo-Hookean law is
# meaningless for this stack (eps -> 1 diverges).
STRAIN_MIN = -0.5
STRAIN_MAX = 0.9


class StackModelError(BenchModelError):
    """The stack model was configured with, or driven into, a value it cannot take."""


class _SampledStack:
    """What both integrators share: the sample period and its steps, the state, C_p.
    ``sample_time``: sample period T, s (> 0); ``substeps``: steps per sample, >= 1."""

    def __init__(self, config: StackParameters, sample_time: float, substeps: int) -> None:
        owner = type(self).__name__
        require_positive(owner, 'sample_time', sample_time, 's', error=StackModelError)
        require_count(owner, 'substeps', substeps, 1, error=StackModelError)
        self.config = config
        self.coefficients = ss.coefficients(config)
        self.sample_time = sample_time
        self.substeps = substeps
        self._h = sample_time / substeps
        self.eps = self.eps_dot = self.eps_1 = self.q = 0.0

    @property
    def state(self) -> NDArray[np.float64]:
        """[eps (1), eps_dot (1/s), eps_1 (1), q_p (C)]."""
        return np.array([self.eps, self.eps_dot, self.eps_1, self.q])

    def capacitance(self) -> float:
        """C_p at the present strain, F (stack Eq. 7)."""
        return stack.capacitance(self.eps, self.config)


class StackIntegrator(_SampledStack):
    """The stack's state advanced sample by sample with RK4 (``substeps`` steps per sample).
    ``sample_time``: sample period T, s (> 0); ``substeps``: RK4 steps per sample, >= 1; ``state``:
    initial state [eps, eps_dot, eps_1, q_p]; zeros (uncharged, at rest) if None."""

    def __init__(
        self, config: StackParameters, sample_time: float, *, substeps: int = 2,
        state: NDArray[np.float64] | None = None,
    ) -> None:
        super().__init__(config, sample_time, substeps)
        x = np.zeros(4) if state is None else np.asarray(state, dtype=float)
        if x.shape != (4,) or not np.all(np.isfinite(x)):
            msg = f'state must be 4 finite values [eps, eps_dot, eps_1, q_p], got {x!r}'
            raise StackModelError(msg)
        self.eps, self.eps_dot, self.eps_1, self.q = (float(v) for v in x)

    def step(self, current: float, load_force: float) -> None:
        """Advance one sample with ``current`` (A into C_p || R_p) and ``load_force`` (N) held.
        raises StackModelError if the strain leaves (-0.5, 0.9) or the state is not finite."""
        x = (self.eps, self.eps_dot, self.eps_1, self.q)
        try:
            x = ss.free_sample(*x, current, load_force, self._h, self.substeps,
                               self.coefficients)
            ok = STRAIN_MIN < x[0] < STRAIN_MAX  # also False for NaN
        except (ArithmeticError, TypeError):  # (1 - eps) < 0 in a stage: complex power
            ok = False
        if not ok:
            msg = (f'stack strain left the model range ({STRAIN_MIN}, {STRAIN_MAX}): '
                   f'eps = {x[0]} (load force {load_force} N, charge {x[3]} C)')
            raise StackModelError(msg)
        self.eps, self.eps_dot, self.eps_1, self.q = x

    def run(self, current, load_force) -> NDArray[np.float64]:
        """Advance one sample per entry of ``current`` and ``load_force`` (arrays, same length).
        returns the states after each sample, shape (n, 4)."""
        current = np.asarray(current, dtype=float)
        load = np.broadcast_to(np.asarray(load_force, dtype=float), current.shape)
        out = np.empty((current.size, 4))
        for i in range(current.size):
            self.step(float(current[i]), float(load[i]))
            out[i] = (self.eps, self.eps_dot, self.eps_1, self.q)
        return out


@dataclasses.dataclass(frozen=True)
class DriveConfig:
    """The test rig's voice-coil drive in position control (Fig. 5), holding the stack's strain.
    The reference is ``step_strains[k]`` (1, each in (-0.5, 0.9)) from ``step_times[k]`` (s, the
    first 0, strictly increasing) on, from the first sample at or after it; ``time_constant``:
    tau_d of the critically damped step response, s, > 0 (10-90 % rise 3.36 tau_d)."""

    step_times: tuple[float, ...] = (0.0,)
    step_strains: tuple[float, ...] = (0.0,)
    time_constant: float = 1.0e-3

    def __post_init__(self) -> None:
        times, strains = tuple(self.step_times), tuple(self.step_strains)
        if not times or len(times) != len(strains):
            msg = (f'DriveConfig: step_times and step_strains must be non-empty and as long '
                   f'as each other, got {times!r} and {strains!r}')
            raise StackModelError(msg)
        if not all(math.isfinite(v) for v in (*times, *strains)):
            msg = f'DriveConfig: steps must be finite, got {times!r} and {strains!r}'
            raise StackModelError(msg)
        if times[0] != 0.0 or any(b <= a for a, b in zip(times, times[1:])):
            msg = f'DriveConfig.step_times must start at 0 s and increase, got {times!r}'
            raise StackModelError(msg)
        if not all(STRAIN_MIN < e < STRAIN_MAX for e in strains):
            msg = (f'DriveConfig.step_strains must lie in ({STRAIN_MIN}, {STRAIN_MAX}), '
                   f'got {strains!r}')
            raise StackModelError(msg)
        require_positive('DriveConfig', 'time_constant', self.time_constant, 's',
                         error=StackModelError)

    def reference(self, t: float) -> float:
        """The strain reference in force at time ``t``, 1.
        ``t``: s."""
        value = self.step_strains[0]
        for ts, e in zip(self.step_times, self.step_strains):
            if t + 1e-12 >= ts:
                value = e
        return value


class HeldStackIntegrator(_SampledStack):
    """The stack with its strain held by the position-controlled drive (blocked or stepped).
    The interface of :class:`StackIntegrator` plus :meth:`load_force`, the load cell's force;
    :meth:`step` ignores its ``load_force``. ``sample_time``: T, s, > 0; ``substeps``: >= 1;
    ``charge``: q_p at t = 0, C."""

    def __init__(
        self, config: StackParameters, drive: DriveConfig, sample_time: float, *,
        substeps: int = 2, charge: float = 0.0,
    ) -> None:
        super().__init__(config, sample_time, substeps)
        if not math.isfinite(charge):
            msg = f'charge must be finite, got {charge}'
            raise StackModelError(msg)
        self.drive = drive
        self._omega = 1.0 / drive.time_constant
        self._samples = 0  # samples advanced so far: t = samples * T
        self.reference = drive.reference(0.0)  # the reference over the next sample
        self.eps = self.reference
        self.eps_dot = 0.0
        self.eps_1 = 0.0
        self.q = float(charge)

    def load_force(self) -> float:
        """Force the drive exerts on the stack (the load cell), N, tension positive.
        ``F = A(eps) sigma_act - m_B z_0 eps_ddot`` (stack Eq. 2, 6, 21) at the present state."""
        cfg = self.config
        return ss.held_load_force(self.eps, self.eps_dot, self.eps_1, self.q, self.reference,
                                  self._omega, cfg.area0, cfg.mass * cfg.z0, self.coefficients)

    def step(self, current: float, load_force: float = 0.0) -> None:
        """Advance one sample with ``current`` (A into C_p || R_p) held; ``load_force`` unused.
        raises StackModelError if the state is not finite."""
        del load_force  # the drive sets the strain
        r = self.reference
        e, v, e1, q = ss.held_sample(self.eps - r, self.eps_dot, self.eps_1, self.q, current,
                                     self._h, self.substeps, self._omega, self.coefficients)
        if not all(math.isfinite(x) for x in (e, v, e1, q)):
            msg = f'held stack state is not finite: {(e + r, v, e1, q)!r}'
            raise StackModelError(msg)
        self._samples += 1
        self.eps, self.eps_dot, self.eps_1, self.q = e + r, v, e1, q
        # the reference that holds over the next sample
        self.reference = self.drive.reference(self._samples * self.sample_time)
