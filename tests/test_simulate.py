"""The integrator against analytic and solve_ivp references; kernel against the registry."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from forcestate.errors import InputError
from forcestate.freerun import initial_state_from_displacement, simulate_model
from forcestate.model import IdentifiedModel, Parameter
from forcestate.simulate import bandlimited_upsample, simulate, transmitted_force_of
from forcestate.terms import SHAPE_PARAMETERS, TERMS, StateData, evaluate


def linear_forced_response(mass, damping, stiffness, amplitude, omega, time):
    """Exact x(t) of M x'' + b x' + k x = A sin(w t) from rest (underdamped)."""
    wn = np.sqrt(stiffness / mass)
    zeta = damping / (2.0 * np.sqrt(stiffness * mass))
    wd = wn * np.sqrt(1.0 - zeta**2)
    g = 1.0 / complex(stiffness - mass * omega**2, damping * omega)
    # steady state x_p = Im(A g e^{jwt})
    xp0 = amplitude * g.imag
    vp0 = amplitude * omega * g.real
    c1 = -xp0
    c2 = (-vp0 + zeta * wn * c1) / wd
    steady = amplitude * np.imag(g * np.exp(1j * omega * time))
    transient = np.exp(-zeta * wn * time) * (c1 * np.cos(wd * time) + c2 * np.sin(wd * time))
    return steady + transient


@pytest.mark.parametrize("interpolation", ["cubic", "bandlimited"])
def test_linear_forced_response_matches_analytic(interpolation):
    mass, damping, stiffness = 2.0, 3.0, 8.0e4
    frequency, fs = 25.0, 5000.0
    time = np.arange(int(0.4 * fs) + 1) / fs  # 10 periods, ends at a zero crossing
    force = 50.0 * np.sin(2 * np.pi * frequency * time)
    sim = simulate({"k1": stiffness, "b1": damping}, mass, force, fs, interpolation=interpolation)
    exact = linear_forced_response(mass, damping, stiffness, 50.0, 2 * np.pi * frequency, time)
    np.testing.assert_allclose(
        sim.displacement,
        exact,
        rtol=0,
        atol=1e-6 * np.max(np.abs(exact)),
        err_msg=f"linear response ({interpolation}) differs from the analytic one by > 1e-6",
    )


DUFFING = {"preload": 0.3, "k1": 4.0e4, "b1": 6.0, "k2": 2.0e6, "k3": 3.0e9, "b3": 0.02}


@pytest.mark.parametrize("interpolation", ["cubic", "bandlimited"])
def test_nonlinear_response_matches_solve_ivp(interpolation):
    mass, fs, frequency, amplitude = 1.5, 4000.0, 22.0, 40.0
    time = np.arange(int(0.5 * fs) + 1) / fs
    force = amplitude * np.sin(2 * np.pi * frequency * time)
    sim = simulate(DUFFING, mass, force, fs, interpolation=interpolation)

    def rhs(t, state):
        x, v = state
        ft = evaluate(DUFFING, StateData(np.array([x]), np.array([v])))[0]
        return [v, (amplitude * np.sin(2 * np.pi * frequency * t) - ft) / mass]

    ref = solve_ivp(
        rhs, (0, time[-1]), [0.0, 0.0], t_eval=time, method="DOP853", rtol=1e-12, atol=1e-15
    )
    scale = np.max(np.abs(ref.y[0]))
    np.testing.assert_allclose(
        sim.displacement,
        ref.y[0],
        rtol=0,
        atol=1e-5 * scale,
        err_msg=f"nonlinear response ({interpolation}) differs from solve_ivp by > 1e-5",
    )


def _shape_values():
    return {"x_db": 2e-4, "p": 30.0, "v_s": 5e-3}


# boucwen runs on its own integrator (memory.boucwen_sim), checked in test_hysteresis.py
@pytest.mark.parametrize("name", sorted(set(TERMS) - {"boucwen"}))
def test_kernel_matches_registry_away_from_zero_velocity(name):
    rng = np.random.default_rng(7)
    x = rng.uniform(-1e-3, 1e-3, 400)
    v = rng.uniform(0.01, 0.2, 400) * rng.choice([-1.0, 1.0], 400)
    q = rng.uniform(-1e-3, 1e-3, 400)
    shape = {s: _shape_values()[s] for s in TERMS[name].shape}
    parameters = {name: 1.7, **shape}
    kernel = transmitted_force_of(parameters, x, v, memory_state=q)
    registry = evaluate(parameters, StateData(x, v, 1000.0, memory_state=q))
    np.testing.assert_allclose(
        kernel,
        registry,
        rtol=1e-12,
        atol=1e-14 * (np.max(np.abs(registry)) or 1.0),
        err_msg=f"compiled kernel and terms.evaluate disagree for '{name}'",
    )
    assert not set(shape) - set(SHAPE_PARAMETERS)


def test_bandlimited_upsample_is_exact_at_samples_and_accurate_between():
    n = np.arange(600)
    values = np.sin(2 * np.pi * 0.11 * n + 0.4)
    fine = bandlimited_upsample(values, 8)
    assert fine.size == (n.size - 1) * 8 + 1
    np.testing.assert_allclose(fine[::8], values, rtol=0, atol=1e-15, err_msg="not exact")
    t = np.arange(fine.size) / 8
    inner = slice(40 * 8, -40 * 8)
    np.testing.assert_allclose(
        fine[inner],
        np.sin(2 * np.pi * 0.11 * t + 0.4)[inner],
        rtol=0,
        atol=1e-4,
        err_msg="band-limited interpolation of a 0.11 fs sine is off by more than 1e-4",
    )


def test_divergence_bound_stops_and_default_raises():
    fs = 1000.0
    force = np.ones(400)
    unstable = {"k1": -1.0e4}
    sim = simulate(unstable, 1.0, force, fs, divergence_bound=1.0)
    assert np.isnan(sim.displacement[-1]), "a diverged simulation must end in NaN"
    assert np.all(np.isfinite(sim.displacement[:5]))
    with pytest.raises(InputError, match="diverged"):
        simulate({"k1": -1.0e4, "k3": -1e12}, 1.0, 1e3 * force, fs)


def test_bad_options_raise_input_error():
    force = np.zeros(10)
    with pytest.raises(InputError, match="interpolation"):
        simulate({"k1": 1.0}, 1.0, force, 100.0, interpolation="spline")
    with pytest.raises(InputError, match="substeps"):
        simulate({"k1": 1.0}, 1.0, force, 100.0, min_substeps=10, max_substeps=5)
    with pytest.raises(InputError, match="sample rate"):
        simulate({"k1": 1.0}, 1.0, force, -1.0)


def _model(values, mass=1.0):
    parameters = {n: Parameter(n, v, "") for n, v in values.items()}
    return IdentifiedModel(Parameter("mass", mass, "kg"), parameters, tuple(values))


def test_initial_state_from_measured_displacement_recovers_the_state():
    fs = 400.0
    time = np.arange(1200) / fs
    force = np.sin(2 * np.pi * 5 * time) + 0.5 * np.sin(2 * np.pi * 13 * time)
    model = _model({"k1": 4000.0, "b1": 2.0, "k3": 1e5})
    full = simulate_model(model, force, fs)
    start = 400
    x0, v0 = initial_state_from_displacement(
        model.values(),
        1.0,
        force[start:],
        full.displacement[start:],
        fs,
        interpolation="bandlimited",
    )
    for name, value, true in (
        ("displacement", x0, full.displacement),
        ("velocity", v0, full.velocity),
    ):
        np.testing.assert_allclose(
            value,
            true[start],
            rtol=0,
            atol=1e-4 * np.max(np.abs(true)),
            err_msg=f"initial {name} not recovered from 50 displacement samples",
        )
    tail = simulate_model(
        model,
        force[start:],
        fs,
        initial="measured",
        measured_displacement=full.displacement[start:],
    )
    scale = np.max(np.abs(full.displacement))
    np.testing.assert_allclose(
        tail.displacement,
        full.displacement[start:],
        rtol=0,
        atol=1e-4 * scale,
        err_msg="a restart from the fitted initial state does not continue the response",
    )
    with pytest.raises(InputError, match="measured displacement"):
        simulate_model(model, force, fs, initial="measured")
    with pytest.raises(InputError, match="initial must be"):
        simulate_model(model, force, fs, initial="guess")


def test_precomputed_drive_and_fixed_substeps():
    rng = np.random.default_rng(11)
    fs, n, factor = 200.0, 800, 8
    force = rng.standard_normal(n)
    parameters, mass = {"k1": 500.0, "b1": 2.0, "k3": 1e5}, 0.3
    options = {"interpolation": "bandlimited", "min_substeps": 16, "max_substeps": 16}
    plain = simulate(parameters, mass, force, fs, **options)
    cached = simulate(
        parameters, mass, force, fs, **options, drive=bandlimited_upsample(force, factor)
    )
    np.testing.assert_allclose(
        cached.displacement, plain.displacement, rtol=0, atol=0, err_msg="drive changes x"
    )
    assert np.all(plain.substeps[1:] == 16), "a fixed sub-step must give 16 steps per sample"
    with pytest.raises(InputError, match="drive must have"):
        simulate(parameters, mass, force, fs, **options, drive=np.zeros(n))
