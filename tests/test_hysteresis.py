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


def boucwen_model_values(p=TRUE) -> dict:
    return {
        "k1": p.k,
        "b1": p.c,
        "boucwen": p.alpha,
        "beta_gamma": p.beta_gamma,
        "beta_delta": p.beta_delta,
    }


def test_boucwen_term_is_the_memory_state_over_alpha():
    from forcestate.terms import StateData, design_matrix, unit_of

    force = sweep_force(3000)
    sim = simulate_boucwen(TRUE, force, FS, substeps=16)
    state = StateData(sim.displacement, sim.velocity, FS)
    shape = {"beta_gamma": TRUE.beta_gamma, "beta_delta": TRUE.beta_delta}
    column = design_matrix(("boucwen",), state, shape)[:, 0]
    np.testing.assert_allclose(
        TRUE.alpha * column,
        sim.hysteretic_force,
        rtol=0,
        # the basis integrates along the sampled velocity (cubic between samples, 15 to 37
        # samples a period here), the simulator along the continuous one
        atol=1e-2 * np.max(np.abs(sim.hysteretic_force)),
        err_msg="alpha * w of the term must be the integrator's hysteretic force z",
    )
    assert unit_of("boucwen") == "N/m" and unit_of("beta_delta") == "1/m"


def test_hysteretic_simulator_matches_solve_ivp_with_extra_terms():
    from forcestate.memory.boucwen_sim import simulate_hysteretic

    fs, n = 6000.0, 6000
    t = np.arange(n) / fs
    values = {**boucwen_model_values(), "k3": 2e9}

    def force_at(time):
        return 40.0 * np.sin(2 * np.pi * (20.0 * time + 15.0 * time**2))

    def rhs(time, s):
        y, v, z = s
        zdot = TRUE.alpha * v - TRUE.beta_gamma * abs(v) * z - TRUE.beta_delta * v * abs(z)
        spring = TRUE.k * y + values["k3"] * y**3
        return [v, (force_at(time) - TRUE.c * v - spring - z) / TRUE.m, zdot]

    ref = solve_ivp(rhs, (0, t[-1]), [0, 0, 0], t_eval=t, rtol=1e-11, atol=1e-14, max_step=2e-4)
    sim = simulate_hysteretic(values, TRUE.m, force_at(t), fs, min_substeps=4)
    scale = np.max(np.abs(ref.y[0]))
    np.testing.assert_allclose(
        sim.displacement, ref.y[0], rtol=0, atol=1e-5 * scale, err_msg="displacement"
    )
    np.testing.assert_allclose(
        TRUE.alpha * sim.memory_state,
        ref.y[2],
        rtol=0,
        atol=1e-5 * np.max(np.abs(ref.y[2])),
        err_msg="hysteretic force z = alpha w",
    )


def test_hysteretic_simulator_refuses_kappa_with_boucwen():
    from forcestate.memory.boucwen_sim import simulate_hysteretic

    values = {**boucwen_model_values(), "kappa": 1.0, "p": 10.0}
    with pytest.raises(InputError, match="kappa"):
        simulate_hysteretic(values, 2.0, sweep_force(100), FS)


def test_cli_identifies_and_simulates_boucwen(tmp_path):
    """identify --terms k1,b1,boucwen --refine simulation recovers the system; simulate
    --model reproduces the record."""
    import json

    from forcestate.cli import main
    from forcestate.memory.boucwen_sim import simulate_hysteretic

    rng = np.random.default_rng(3)
    n_period = 2048
    lines = np.arange(14, 410)  # 5.1-150 Hz at fs / n_period = 0.366 Hz
    phase = rng.uniform(0, 2 * np.pi, lines.size)
    t = np.arange(2 * n_period) / FS
    force = np.cos(np.outer(t, 2 * np.pi * lines * FS / n_period) + phase).sum(axis=1)
    force *= 50.0 / np.sqrt(np.mean(force**2))
    y = simulate_hysteretic(
        boucwen_model_values(), TRUE.m, force, FS, interpolation="bandlimited"
    ).displacement
    data = tmp_path / "est.csv"
    np.savetxt(
        data,
        np.column_stack([t, force, y]),
        delimiter=",",
        header="time,force,displacement",
        comments="",
    )
    out = tmp_path / "bw.json"
    code = main(
        [
            "identify",
            str(data),
            "--fit-mass",
            "--terms",
            "k1,b1,boucwen",
            "--refine",
            "simulation",
            "--json",
            str(out),
            "--quiet",
        ]
    )
    assert code == 0
    saved = json.loads(out.read_text())
    expected = {
        "k1": TRUE.k,
        "b1": TRUE.c,
        "boucwen": TRUE.alpha,
        "beta_gamma": TRUE.beta_gamma,
        "beta_delta": TRUE.beta_delta,
    }
    # the damping is the weakest: 1 % of its value; every stiffness-like quantity 0.1 %
    tolerance = {"b1": 1e-2}
    for name, value in expected.items():
        np.testing.assert_allclose(
            saved["parameters"][name]["value"], value, rtol=tolerance.get(name, 1e-3), err_msg=name
        )
    assert saved["parameters"]["beta_gamma"]["unit"] == "1/m"
    np.testing.assert_allclose(saved["mass"]["value"], TRUE.m, rtol=1e-3, err_msg="mass")
    sim = tmp_path / "sim.csv"
    assert (
        main(["simulate", "--model", str(out), "--input", str(data), "--out", str(sim), "--quiet"])
        == 0
    )
    simulated = np.genfromtxt(sim, delimiter=",", names=True)["displacement"]
    np.testing.assert_allclose(
        simulated,
        y,
        rtol=0,
        atol=1e-3 * np.max(np.abs(y)),
        err_msg="simulate --model of the identified model",
    )


def test_true_parameters_reproduce_the_benchmark_records(shared_data):
    """simulate --model's integrator on the published system against the benchmark's data."""
    from scipy.io import loadmat

    from forcestate.freerun import simulate_model
    from forcestate.model import IdentifiedModel, Parameter
    from forcestate.terms import unit_of

    folder = shared_data / "boucwen"
    if not folder.is_dir():
        pytest.skip(f"Bouc-Wen data folder {folder} is absent")

    def load(name):
        return np.asarray(loadmat(folder / f"{name}.mat")[name], float).ravel()

    values = boucwen_model_values()
    model = IdentifiedModel(
        Parameter("mass", TRUE.m, "kg"),
        {name: Parameter(name, v, unit_of(name)) for name, v in values.items()},
        ("k1", "b1", "boucwen"),
    )
    um, ym = load("uval_multisine"), load("yval_multisine")
    sim = simulate_model(model, np.tile(um, 5), FS)
    steady = sim.displacement[3 * um.size : 4 * um.size]
    error = float(np.sqrt(np.mean((steady - ym) ** 2)))
    assert error < 1e-6, f"multisine RMS {error:.3g} m of the true parameters"
    # the sweep (153,000 samples from rest) differs from the benchmark's own integrator by
    # 2.56e-6 m RMS; ours is converged there (8 and 32 sub-steps agree far below that)
    u, y = load("uval_sinesweep"), load("yval_sinesweep")
    coarse = simulate_model(model, u, FS, min_substeps=8).displacement
    fine = simulate_model(model, u, FS, min_substeps=32).displacement
    change = float(np.sqrt(np.mean((coarse - fine) ** 2)))
    assert change < 2e-7, f"RK4 8 -> 32 sub-steps changes the sweep by {change:.3g} m RMS"
    error = float(np.sqrt(np.mean((coarse - y) ** 2)))
    assert error < 3e-6, f"sine-sweep RMS {error:.3g} m of the true parameters"


def test_memory_offers_a_boucwen_model_for_hysteresis(tmp_path):
    """forcestate memory: a hysteretic verdict comes with a fitted Bouc-Wen model."""
    import json

    from forcestate.cli import main
    from forcestate.excitation import modulated_sine

    params = BoucWenParameters.from_classic(1.0, 5.0, 5e4, 5e4, 1e3, 0.8, -1.1)
    rng = np.random.default_rng(5)
    files = []
    for f in (1.0, 3.0, 9.0):
        ex = modulated_sine(f, 150.0, 20, 100.0 * f)
        sim = simulate_boucwen(params, ex.force, ex.sample_rate, substeps=4)
        a = np.gradient(sim.velocity, 1.0 / ex.sample_rate)
        noisy = [
            s + 0.004 * np.std(s) * rng.standard_normal(s.size)
            for s in (ex.force, sim.displacement, a)
        ]
        path = tmp_path / f"test_{f:g}.csv"
        t = np.arange(ex.force.size) / ex.sample_rate
        np.savetxt(
            path,
            np.column_stack([t, *noisy]),
            delimiter=",",
            header="time,force,displacement,acceleration",
            comments="",
        )
        files.append(str(path))
    out = tmp_path / "memory.json"
    assert main(["memory", *files, "--mass", "1", "--json", str(out), "--quiet"]) == 0
    saved = json.loads(out.read_text())
    assert saved["kind"] == "hysteretic"
    offer = saved["hysteresis_model"]
    assert offer["terms"] == ["k1", "b1", "boucwen"] and "--terms k1,b1,boucwen" in offer["command"]
    values = {name: p["value"] for name, p in offer["parameters"].items()}
    # at small amplitude the joint is k + alpha stiff; the fit must carry that sum
    np.testing.assert_allclose(
        values["k1"] + values["boucwen"],
        params.k + params.alpha,
        rtol=0.1,
        err_msg="k1 + alpha [N/m]",
    )
    assert offer["parameters"]["beta_gamma"]["unit"] == "1/m"


def test_boucwen_cycle_is_linear_at_small_amplitude_and_dissipates_at_large():
    from forcestate.plots.memory import boucwen_cycle

    small = 1e-3 / abs(TRUE.beta_delta)  # |beta| A = 1e-3: z = alpha x to first order
    x, z = boucwen_cycle(TRUE.alpha, TRUE.beta_gamma, TRUE.beta_delta, small)
    np.testing.assert_allclose(
        z,
        TRUE.alpha * x,
        rtol=0,
        atol=3e-3 * TRUE.alpha * small,
        err_msg="small-amplitude loop is the spring alpha x",
    )
    x, z = boucwen_cycle(TRUE.alpha, TRUE.beta_gamma, TRUE.beta_delta, 1e-3)
    area = abs(float(np.sum(0.5 * (z[1:] + z[:-1]) * np.diff(x))))  # dissipated energy [J]
    assert area > 0.01 * TRUE.alpha * 1e-3**2, f"loop area {area:.3g} J"


def test_report_draws_the_hysteresis_of_a_boucwen_fit(tmp_path):
    from forcestate.memory.boucwen_sim import simulate_hysteretic
    from forcestate.pipeline import identify
    from forcestate.recording import Recording
    from forcestate.report import write_report

    force = sweep_force(6000)
    sim = simulate_hysteretic(boucwen_model_values(), TRUE.m, force, FS)
    recording = Recording.from_arrays(sample_rate=FS, force=force, displacement=sim.displacement)
    result = identify(recording, mass=TRUE.m, terms="k1,b1,boucwen", uncertainty=False)
    path = write_report(tmp_path / "r.html", identification=result, interactive=False)
    text = path.read_text(encoding="utf-8")
    assert "Hysteresis loops of the identified Bouc-Wen term" in text


def _chirp(time):
    return 40.0 * np.sin(2 * np.pi * (20.0 * time + 10.0 * time**2))


@pytest.mark.parametrize("nu", [1.0, 1.5])
def test_one_integrator_converges_to_solve_ivp(nu):
    """Both entry points run one RK4 kernel; against DOP853 at rtol 1e-12 its error falls
    with the sub-step (the |y'| kink at each reversal limits the order to about 2):
    at 64 sub-steps a sample it was 3.6e-6 (nu = 1) and 2.5e-7 (nu = 1.5) of max |y|."""
    n, substeps = 1500, 64
    beta = 1e3 * TRUE.alpha ** (1.0 - nu)  # the same loop size in z for every nu
    p = BoucWenParameters.from_classic(TRUE.m, TRUE.c, TRUE.k, TRUE.alpha, beta, 0.8, -1.1, nu)
    t = np.arange(n) / FS

    def rhs(time, s):
        y, v, z = s
        power = abs(z) ** (nu - 1.0)
        zdot = p.alpha * v - p.beta_gamma * abs(v) * power * z - p.beta_delta * v * power * abs(z)
        return [v, (_chirp(time) - p.c * v - p.k * y - z) / p.m, zdot]

    ref = solve_ivp(rhs, (0, t[-1]), [0, 0, 0], t_eval=t, method="DOP853", rtol=1e-12, atol=1e-15)
    errors = {}
    for steps in (16, substeps):
        dense = _chirp(np.arange(2 * steps * (n - 1) + 1) / (2 * steps * FS))
        sim = simulate_boucwen(p, _chirp(t), FS, substeps=steps, dense_force=dense)
        errors[steps] = np.max(np.abs(sim.displacement - ref.y[0]))
    scale = np.max(np.abs(ref.y[0]))
    np.testing.assert_allclose(
        sim.displacement, ref.y[0], rtol=0, atol=1e-5 * scale, err_msg="y [m] vs solve_ivp"
    )
    np.testing.assert_allclose(
        sim.hysteretic_force,
        ref.y[2],
        rtol=0,
        atol=1e-5 * np.max(np.abs(ref.y[2])),
        err_msg="z [N] vs solve_ivp",
    )
    assert errors[substeps] < errors[16] / 4, errors  # converges (order >= 1)


def test_registry_form_and_classic_form_are_one_integration():
    """simulate_hysteretic (M x'' + k1 x + b1 x' + alpha w) and simulate_boucwen
    (m y'' + c y' + k y + z) of the same system agree to rounding: z = alpha w."""
    from forcestate.memory.boucwen_sim import simulate_hysteretic

    force = sweep_force(3000)
    classic = simulate_boucwen(TRUE, force, FS, substeps=16)
    registry = simulate_hysteretic(boucwen_model_values(), TRUE.m, force, FS, min_substeps=16)
    scale = np.max(np.abs(classic.displacement))
    np.testing.assert_allclose(
        registry.displacement, classic.displacement, rtol=0, atol=1e-12 * scale, err_msg="x [m]"
    )
    np.testing.assert_allclose(
        TRUE.alpha * registry.memory_state,
        classic.hysteretic_force,
        rtol=0,
        atol=1e-12 * np.max(np.abs(classic.hysteretic_force)),
        err_msg="alpha w [N] against z",
    )
