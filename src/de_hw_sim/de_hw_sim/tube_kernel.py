"""
The tube's per-sample mechanics loop, compiled by numba: the loop of
:meth:`de_hw_sim.tube.TubeModel.advance` on plain floats.

Paper: 000_5ecb031110125d4a.txt, Sec. II (the tube's mechanics of :mod:`de_hw_sim.tube`).
:func:`advance_block` integrates one block by exponential Euler with the frozen Jacobian,
``x_{k+1} = x_k + Phi f(x_k, v_k)``, from the held state ``[l1, l2, xi]``. It is the same
arithmetic in the same operation order as the Python loop in ``TubeModel.advance`` (no
``fastmath``: no reassociation, no fused multiply-adds), so both give the same bits
(``test_tube_kernel.py``). The one power in it, ``l3^2 = 1 / (l1 l2)^2``, is CPython's
``x ** 2``, which calls the C library's ``pow``; a literal exponent would let LLVM turn it into
``x * x``, which can differ in the last bit, so the exponent arrives as data (``k[K_TWO]``)
and the compiled loop calls the same ``pow``.

The machine code is cached on disk beside this module (``cache=True``): the first process on
a machine compiles it, later ones load it. Without numba (:data:`de_node_common.jit.AVAILABLE`
False) :class:`de_hw_sim.tube.TubeModel` runs its Python loop and says so.
"""

from __future__ import annotations

from de_node_common.jit import njit

# The constants ``k`` of :func:`advance_block` (:func:`constants`): Phi row by row, the
# long-term and set moduli and the creep modulus (Pa), the rest stretches, the inverse
# viscosities (1 / (Pa s)) and creep time (1/s), and the exponent 2.0 (module docstring).
(K_P00, K_P01, K_P02, K_P10, K_P11, K_P12, K_P20, K_P21, K_P22, K_MU, K_MS, K_KC, K_R1, K_R2,
 K_I1, K_I2, K_IC, K_TWO) = range(18)


def constants(phi, equilibrium_modulus, set_modulus, creep_modulus, rest_axial, rest_hoop,
              axial_viscosity, hoop_viscosity, creep_time):
    """The ``k`` array of :func:`advance_block`, as ``TubeModel.advance`` forms its locals."""
    import numpy as np

    (p00, p01, p02), (p10, p11, p12), (p20, p21, p22) = phi.tolist()
    return np.array([
        p00, p01, p02, p10, p11, p12, p20, p21, p22,
        equilibrium_modulus, set_modulus, creep_modulus, rest_axial, rest_hoop,
        1.0 / axial_viscosity, 1.0 / hoop_viscosity, 1.0 / creep_time, 2.0,
    ])


@njit(cache=True)
def advance_block(w, k, s_ext, state, axial, hoop, axial_rate, hoop_rate):  # pragma: no cover
    """
    Advance the tube over one block; the state ``[l1, l2, xi]`` is updated in place.

    :param w: eps v_p^2 / H0^2 of each sample, Pa, shape (n,).
    :param k: the constants (:func:`constants`).
    :param s_ext: the axial nominal stress of weight and load over the block, Pa.
    :param state: [l1, l2, xi], updated to the state after the block.
    :param axial: out, l1 at each sample (before its step).
    :param hoop: out, l2 at each sample.
    :param axial_rate: out, dl1/dt at each sample, 1/s.
    :param hoop_rate: out, dl2/dt at each sample, 1/s.
    """
    p00, p01, p02 = k[K_P00], k[K_P01], k[K_P02]
    p10, p11, p12 = k[K_P10], k[K_P11], k[K_P12]
    p20, p21, p22 = k[K_P20], k[K_P21], k[K_P22]
    mu, ms, kc = k[K_MU], k[K_MS], k[K_KC]
    r1, r2 = k[K_R1], k[K_R2]
    i1, i2, ic = k[K_I1], k[K_I2], k[K_IC]
    two = k[K_TWO]
    l1, l2, xi = state[0], state[1], state[2]
    for j in range(w.shape[0]):
        q = 1.0 / (l1 * l2) ** two
        b1 = l1 / r1
        b2 = l2 / r2
        bq = 1.0 / (b1 * b2) ** two
        p = w[j] * l1 * l2  # Maxwell stress eps E^2 l1 l2
        creep = l1 - xi
        s1 = (mu * (l1 * l1 - q) + ms * (b1 * b1 - bq)) / l1 + kc * creep
        s2 = (mu * (l2 * l2 - q) + ms * (b2 * b2 - bq)) / l2
        f0 = (s_ext + p * l2 - s1) * i1
        f1 = (p * l1 - s2) * i2
        f2 = creep * ic
        axial[j] = l1
        hoop[j] = l2
        axial_rate[j] = f0
        hoop_rate[j] = f1
        l1 += p00 * f0 + p01 * f1 + p02 * f2
        l2 += p10 * f0 + p11 * f1 + p12 * f2
        xi += p20 * f0 + p21 * f1 + p22 * f2
    state[0] = l1
    state[1] = l2
    state[2] = xi
