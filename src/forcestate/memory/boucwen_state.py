"""The Bouc-Wen hysteretic state w in time: z' = alpha y' - beta (gamma |y'| |z|^(nu-1) z +
delta y' |z|^nu), integrated by RK4 with y' interpolated between samples.

Numba only (no simulator, no registry), so the registry's ``boucwen`` basis
(:mod:`forcestate.terms`) and the integrators of :mod:`forcestate.memory.boucwen_sim` share it
without an import cycle.
"""

from __future__ import annotations

import numba
import numpy as np

from forcestate.signals import cubic_lagrange

__all__ = ["hysteretic_rate", "z_in_time_kernel"]


@numba.njit(cache=True)
def hysteretic_rate(v, z, alpha, beta_gamma, beta_delta, nu):
    az = abs(z)
    if nu == 1.0:
        return alpha * v - beta_gamma * abs(v) * z - beta_delta * v * az
    power = az ** (nu - 1.0)
    return alpha * v - beta_gamma * abs(v) * power * z - beta_delta * v * power * az


@numba.njit(cache=True)
def z_in_time_kernel(velocity, dt, alpha, bg, bd, nu, substeps):
    # z' = f(y', z) with y' interpolated between samples (cubic Lagrange)
    n = velocity.size
    zs = np.empty(n)
    z = 0.0
    zs[0] = z
    h = dt / substeps
    for i in range(n - 1):
        for s in range(substeps):
            va = cubic_lagrange(velocity, i, s / substeps)
            vb = cubic_lagrange(velocity, i, (s + 0.5) / substeps)
            vc = cubic_lagrange(velocity, i, (s + 1.0) / substeps)
            k1 = hysteretic_rate(va, z, alpha, bg, bd, nu)
            k2 = hysteretic_rate(vb, z + 0.5 * h * k1, alpha, bg, bd, nu)
            k3 = hysteretic_rate(vb, z + 0.5 * h * k2, alpha, bg, bd, nu)
            k4 = hysteretic_rate(vc, z + h * k3, alpha, bg, bd, nu)
            z += h * (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0
        zs[i + 1] = z
    return zs
