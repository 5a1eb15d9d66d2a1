"""Bouc-Wen memory state: integrator, identifiability, equation and simulation error fits."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from forcestate.errors import InputError
from forcestate.memory.hysteresis import (
    BoucWenParameters,
    derivatives_from_displacement,
    identify_boucwen,
    periodic_dense_force,
    simulate_boucwen,
)

FS = 750.0
TRUE = BoucWenParameters.from_classic(2.0, 10.0, 5e4, 5e4, 1e3, 0.8, -1.1)


def sweep_force(n=15000, amplitude=40.0):
    t = np.arange(n) / FS
    f0, f1 = 20.0, 50.0
    phase = 2 * np.pi * (f0 * t + 0.5 * (f1 - f0) * t**2 / t[-1])
    return amplitude * np.sin(phase)


def test_rk4_matches_solve_ivp():
    force = sweep_force(1500)
    sim = simulate_boucwen(TRUE, force, FS, substeps=16)
    t = np.arange(force.size) / FS

    def rhs(time, s):
        u = np.interp(time, t, force)
        y, v, z = s
        zdot = TRUE.alpha * v - TRUE.beta_gamma * abs(v) * z - TRUE.beta_delta * v * abs(z)
        return [v, (u - TRUE.c * v - TRUE.k * y - z) / TRUE.m, zdot]

    # linear force interpolation in both, for a like-for-like reference
    fine = np.interp(np.arange(2 * 16 * (force.size - 1) + 1) / 32.0, np.arange(force.size), force)
    sim = simulate_boucwen(TRUE, force, FS, substeps=16, dense_force=fine)
    ref = solve_ivp(rhs, (0, t[-1]), [0, 0, 0], t_eval=t, rtol=1e-10, atol=1e-13, max_step=1e-4)
    scale = np.max(np.abs(ref.y[0]))
    np.testing.assert_allclose(
        sim.displacement, ref.y[0], rtol=0, atol=2e-4 * scale, err_msg="displacement vs solve_ivp"
    )


def test_only_products_of_beta_are_identifiable():
    force = sweep_force(3000)
    other = BoucWenParameters.from_classic(2.0, 10.0, 5e4, 5e4, 2e3, 0.4, -0.55)
    a = simulate_boucwen(TRUE, force, FS).displacement
    b = simulate_boucwen(other, force, FS).displacement
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-15, err_msg="beta normalisation")
    classic = TRUE.classic(beta=1e3)
    np.testing.assert_allclose(
        [classic["gamma"], classic["delta"]], [0.8, -1.1], rtol=1e-12, err_msg="classic form"
    )


def test_high_order_derivatives_of_a_sine():
    t = np.arange(3000) / FS
    w = 2 * np.pi * 30.0
    v, a = derivatives_from_displacement(np.sin(w * t), FS, order=8)
    inner = slice(10, -10)
    np.testing.assert_allclose(
        v[inner], w * np.cos(w * t[inner]), rtol=0, atol=1e-5 * w, err_msg="velocity"
    )
    np.testing.assert_allclose(
        a[inner], -(w**2) * np.sin(w * t[inner]), rtol=0, atol=1e-4 * w**2, err_msg="acceleration"
    )


def test_identify_synthetic_sweep():
    force = sweep_force(12000)
    y = simulate_boucwen(TRUE, force, FS, substeps=16).displacement
    fit = identify_boucwen(force, y, FS, refine=True)
    assert fit.simulation_rms < 1e-3 * np.sqrt(np.mean(y**2)), fit.summary()
    got = fit.parameters
    for name in ("m", "k", "alpha", "beta_gamma", "beta_delta"):
        np.testing.assert_allclose(getattr(got, name), getattr(TRUE, name), rtol=0.02, err_msg=name)
    assert fit.to_dict()["identifiable"][3] == "alpha"


def test_input_errors():
    with pytest.raises(InputError):
        simulate_boucwen(TRUE, [1.0, 2.0], FS)
    with pytest.raises(InputError):
        simulate_boucwen(TRUE, sweep_force(100), FS, dense_force=np.zeros(3))
    with pytest.raises(InputError):
        derivatives_from_displacement(np.zeros(50), FS, order=3)
    with pytest.raises(InputError):
        simulate_boucwen(TRUE, sweep_force(100), -1.0)


def test_periodic_dense_force_layout():
    force = np.sin(2 * np.pi * np.arange(64) / 64)
    dense = periodic_dense_force(force, 4, 3)
    assert dense.size == 2 * 4 * (3 * 64 - 1) + 1
    np.testing.assert_allclose(
        dense[::8],
        np.tile(force, 3)[: dense[::8].size],
        atol=1e-12,
        err_msg="dense force hits the samples",
    )


def test_boucwen_benchmark_floor(shared_data):
    from scipy.io import loadmat

    folder = shared_data / "boucwen"
    if not folder.is_dir():
        pytest.skip(f"Bouc-Wen data folder {folder} is absent")

    def load(name):
        return np.asarray(loadmat(folder / f"{name}.mat")[name], float).ravel()

    u, y = load("uval_sinesweep"), load("yval_sinesweep")
    um, ym = load("uval_multisine"), load("yval_multisine")
    fit = identify_boucwen(u, y, FS, refine=False)
    sim = simulate_boucwen(
        fit.parameters, np.tile(um, 3), FS, substeps=8, dense_force=periodic_dense_force(um, 8, 3)
    )
    error = float(np.sqrt(np.mean((sim.displacement[-um.size :] - ym) ** 2)))
    assert error < 1.87e-5, f"multisine RMS {error:.3g} m not below PNLSS 1.87e-5 m"
