"""Multi-test memory analysis: planes, HAC errors, chi-square tests, joint linear-memory fit."""

from __future__ import annotations

import json

import numpy as np
import pytest

from forcestate.cli import main
from forcestate.errors import InputError
from forcestate.excitation import modulated_sine
from forcestate.memory import (
    LinearMemoryModel,
    analyse_memory,
    forcing_frequency,
    hac_covariance,
    homogeneity_chi2,
)
from forcestate.memory.stats import homogeneity_chi2_joint
from forcestate.recording import Recording
from forcestate.simulate import measure, simulate

MASS = 1.0
MEMORY = {"k1": 1e5, "b1": 5.0, "kappa": 5e4, "p": 2.0 * np.pi * 2.0}
PLAIN = {"k1": 1e5, "b1": 5.0}
FREQUENCIES = (0.2, 2.0, 20.0)
NOISE = {"force": 0.004, "acceleration": 0.004, "displacement": 0.004}


def records(parameters, seed, frequencies=FREQUENCIES, amplitude=100.0):
    rng = np.random.default_rng(seed)
    out = []
    for f in frequencies:
        ex = modulated_sine(f, amplitude, 20, 100.0 * f)
        sim = simulate(parameters, MASS, ex.force, ex.sample_rate)
        out.append(measure(sim, noise=NOISE, rng=rng))
    return out


@pytest.fixture(scope="module")
def memory_records():
    return records(MEMORY, 3)


@pytest.fixture(scope="module")
def plain_records():
    return records(PLAIN, 4)


def test_forcing_frequency_between_bins():
    fs = 1000.0
    t = np.arange(4000) / fs
    value = forcing_frequency(np.sin(2 * np.pi * 12.34 * t), fs)
    np.testing.assert_allclose(value, 12.34, rtol=2e-3, err_msg="spectral peak")


def test_hac_errors_grow_for_correlated_residuals():
    rng = np.random.default_rng(0)
    n = 20000
    x = np.sin(np.linspace(0, 60, n))
    design = np.column_stack([x, np.ones(n)])
    white = rng.standard_normal(n)
    coloured = np.convolve(white, np.ones(50) / np.sqrt(50), mode="same")
    cov_white, _ = hac_covariance(design, white)
    cov_col, lags = hac_covariance(design, coloured)
    assert lags > 20
    # the OLS covariance of the coloured residual would be ~ the white one
    assert cov_col[0, 0] > 10 * cov_white[0, 0]


def test_homogeneity_chi2_of_equal_estimates_is_zero():
    cov = np.eye(2)[None].repeat(3, axis=0)
    chi2, dof, mean = homogeneity_chi2([[1.0, 2.0]] * 3, cov)
    assert dof == 4
    np.testing.assert_allclose(chi2, 0.0, atol=1e-12, err_msg="chi2")
    np.testing.assert_allclose(mean, [1.0, 2.0], rtol=1e-12, err_msg="mean")


def test_linear_memory_model_effective_limits():
    model = LinearMemoryModel(k1=100.0, b1=1.0, kappa=50.0, p=10.0)
    k, b = model.effective([1e-6, 1e6])
    np.testing.assert_allclose(k, [100.0, 150.0], rtol=1e-6, err_msg="k_eff limits")
    np.testing.assert_allclose(b, [1.0 + 5.0, 1.0], rtol=1e-6, err_msg="b_eff limits")


def test_memory_joint_detected_and_identified(memory_records):
    result = analyse_memory(memory_records, mass=MASS)
    assert result.memory_detected and result.kind == "linear", result.summary()
    model = result.linear_memory
    np.testing.assert_allclose(model.kappa, MEMORY["kappa"], rtol=0.05, err_msg="kappa")
    np.testing.assert_allclose(model.p, MEMORY["p"], rtol=0.05, err_msg="p")
    np.testing.assert_allclose(model.k1, MEMORY["k1"], rtol=0.02, err_msg="k1")
    # the augmented map fits every test at least as well as that test's own plane
    assert max(model.residual_ratio) < 1.1
    data = result.to_dict()
    assert set(data["memory_model"]) >= {"k1", "b1", "kappa", "p"}
    # k_eff rises with frequency from k1 towards k1 + kappa
    k_eff = [t.k_eff for t in result.tests]
    assert k_eff[0] < k_eff[1] < k_eff[2]


@pytest.mark.parametrize("estimator", ["observer", None])
def test_plain_joint_has_no_memory_and_consistent_planes(plain_records, estimator):
    result = analyse_memory(plain_records, mass=MASS, estimator=estimator)
    assert not result.memory_detected and result.kind == "none", result.summary()
    assert "memory_model" not in result.to_dict()
    k = np.array([t.k_eff for t in result.tests])
    dk = np.array([t.k_eff_stderr for t in result.tests])
    assert np.all(np.abs(k - PLAIN["k1"]) < 4 * dk + 1e-3 * PLAIN["k1"])
    if estimator == "observer":  # at 100 samples a cycle its planes agree within their errors
        assert result.frequency_test.p_value > 0.01
    # the smoother's (the default's) differ by a few 1e-4 of the dynamic stiffness
    assert result.frequency_test.effect < 1e-3, result.summary()


def test_amplitude_dependent_hysteresis_is_hysteretic():
    # an elastoplastic-like memory: Bouc-Wen force added through the applied force is
    # not available in the simulator, so use records of the Bouc-Wen integrator
    from forcestate.memory.hysteresis import BoucWenParameters, simulate_boucwen

    params = BoucWenParameters.from_classic(1.0, 5.0, 5e4, 5e4, 1e3, 0.8, -1.1)
    rng = np.random.default_rng(5)
    recs = []
    for f in (1.0, 3.0, 9.0):
        ex = modulated_sine(f, 150.0, 20, 100.0 * f)
        sim = simulate_boucwen(params, ex.force, ex.sample_rate, substeps=4)
        x = sim.displacement
        a = np.gradient(sim.velocity, 1.0 / ex.sample_rate)
        recs.append(
            Recording.from_arrays(
                sample_rate=ex.sample_rate,
                force=ex.force + 0.004 * np.std(ex.force) * rng.standard_normal(x.size),
                displacement=x + 0.004 * np.std(x) * rng.standard_normal(x.size),
                acceleration=a + 0.004 * np.std(a) * rng.standard_normal(x.size),
            )
        )
    result = analyse_memory(recs, mass=params.m)
    assert result.memory_detected and result.kind == "hysteretic", result.summary()
    assert result.amplitude_test.significant


def test_input_errors():
    with pytest.raises(InputError):
        analyse_memory([])
    with pytest.raises(InputError):
        analyse_memory(records(PLAIN, 0, frequencies=(2.0,)), mass=1.0, significance=2.0)


def test_cli_memory_json_contract(tmp_path, memory_records):
    paths = []
    for i, rec in enumerate(memory_records):
        path = tmp_path / f"test{i}.npz"
        np.savez(path, time=rec.time, **{r.value: ch.data for r, ch in rec.channels.items()})
        paths.append(str(path))
    out = tmp_path / "memory.json"
    assert main(["memory", *paths, "--mass", "1", "--json", str(out), "--quiet"]) == 0
    data = json.loads(out.read_text())
    assert data["memory_detected"] is True and data["kind"] == "linear"
    assert [t["file"] for t in data["tests"]] == paths
    for test in data["tests"]:
        assert {
            "frequency_hz",
            "amplitude",
            "k_eff",
            "b_eff",
            "k_eff_stderr",
            "b_eff_stderr",
        } <= set(test)
    assert {"k1", "b1", "kappa", "p"} <= set(data["memory_model"])
    assert main(["memory", *paths, "--quiet"]) == 2
    assert main(["memory", *paths, "--mass", "1", "--fit-mass", "--quiet"]) == 2


def test_homogeneity_chi2_keeps_precise_directions():
    # parameters of very different scale (k3 ~ 1e10 N/m^3 beside a preload ~ 1 N): a pinv
    # of the raw covariance drops the tiny eigenvalue that carries the difference
    cov = np.array([np.diag([1e-20, 1.0])] * 2)
    chi2, _, _ = homogeneity_chi2([[0.0, 0.0], [2e-10, 0.0]], cov)
    np.testing.assert_allclose(chi2, 2.0, rtol=1e-9, err_msg="chi2 of scaled parameters")


def bouc_wen_records(cases, seed=5):
    from forcestate.memory.hysteresis import BoucWenParameters, simulate_boucwen

    params = BoucWenParameters.from_classic(1.0, 5.0, 5e4, 5e4, 1e3, 0.8, -1.1)
    rng = np.random.default_rng(seed)
    recs = []
    for f, amplitude in cases:
        ex = modulated_sine(f, amplitude, 20, 100.0 * f)
        sim = simulate_boucwen(params, ex.force, ex.sample_rate, substeps=4)
        x = sim.displacement
        a = np.gradient(sim.velocity, 1.0 / ex.sample_rate)
        recs.append(
            Recording.from_arrays(
                sample_rate=ex.sample_rate,
                force=ex.force + 0.004 * np.std(ex.force) * rng.standard_normal(x.size),
                displacement=x + 0.004 * np.std(x) * rng.standard_normal(x.size),
                acceleration=a + 0.004 * np.std(a) * rng.standard_normal(x.size),
            )
        )
    return params, recs


def test_bouc_wen_loss_stiffness_is_rate_independent():
    # two frequencies x two amplitudes: the loss stiffness omega b_eff grows with amplitude
    # and is the same at both frequencies in every shared amplitude band
    params, recs = bouc_wen_records([(1.0, 60.0), (1.0, 150.0), (8.0, 60.0), (8.0, 150.0)])
    result = analyse_memory(recs, mass=params.m)
    loss = result.loss_stiffness
    assert result.kind == "hysteretic", result.summary()
    assert loss.rate_independent_hysteresis, loss.summary()
    assert loss.amplitude_test.significant and not loss.rate_test.significant
    shared = np.isfinite(loss.loss_stiffness[0]) & np.isfinite(loss.loss_stiffness[2])
    assert shared.sum() >= 2
    np.testing.assert_allclose(
        loss.loss_stiffness[2, shared],
        loss.loss_stiffness[0, shared],
        rtol=0.2,
        err_msg="loss stiffness at 8 Hz vs 1 Hz, same amplitude bands",
    )
    data = result.to_dict()["loss_stiffness"]
    assert data["rate_independent_hysteresis"] is True


def test_linear_memory_loss_is_not_rate_independent(memory_records, plain_records):
    memory = analyse_memory(memory_records, mass=MASS).loss_stiffness
    assert memory.rate_test.significant and not memory.rate_independent_hysteresis
    plain_result = analyse_memory(plain_records, mass=MASS)
    plain = plain_result.loss_stiffness
    assert not plain.amplitude_test.significant, plain.summary()
    # without memory the loss is omega b1 only: c within 3 standard errors of the true b1,
    # the standard error being that of the most precise test's b_eff (the 20 Hz test,
    # whose loss omega b_eff is the largest, dominates the fit of c; about 0.12 N s/m)
    stderr = min(t.b_eff_stderr for t in plain_result.tests)
    np.testing.assert_allclose(
        plain.viscous_damping, PLAIN["b1"], rtol=0, atol=3 * stderr, err_msg="b1 [N s/m]"
    )


def test_mass_fitted_jointly_over_all_tests(plain_records):
    result = analyse_memory(plain_records)
    joint = result.joint_mass
    assert joint is not None and 0 < joint.stderr < 0.02, joint
    # the mass comes from the smoother's states, low-passed at 10 x the test band (the
    # observer's in-band state errors biased it to 0.90 kg on this seed); measured
    # over seeds 0-9: mean 0.993, spread 0.006 kg, HAC stderr 0.008-0.013 kg
    np.testing.assert_allclose(
        joint.mass, MASS, rtol=0.0, atol=3.0 * joint.stderr, err_msg="joint mass, 3 stderr"
    )
    assert {t.mass for t in result.tests} == {joint.mass}
    # the 0.2 Hz test carries almost no inertia, the 20 Hz test most of it
    assert joint.inertia_ratio[0] < 0.01 < joint.inertia_ratio[2]
    # a memoryless joint is reported as memoryless with the mass fitted as well
    assert not result.memory_detected and result.kind == "none", result.summary()
    assert result.frequency_test.p_value > 0.01, result.summary()
    # the smoother's planes (the default's) are off by up to 6e-4 of k1 at 100 samples a
    # cycle and 0.4 % noise, several HAC errors (the observer's were within 4)
    k = np.array([t.k_eff for t in result.tests])
    dk = np.array([t.k_eff_stderr for t in result.tests])
    assert np.all(np.abs(k - PLAIN["k1"]) < 4 * dk + 1e-3 * PLAIN["k1"]), (k, dk)


def test_joint_homogeneity_counts_shared_errors():
    # two planes whose k differ by one standard deviation of a shared (fully correlated)
    # error, as a common mass error moves them: chi^2 = 1, not the 200 of independent errors
    shared = np.outer([1.0, 0.0, -1.0, 0.0], [1.0, 0.0, -1.0, 0.0])
    cov = 1e-6 * np.eye(4) + shared
    chi2, dof, _ = homogeneity_chi2_joint([[1.0, 0.0], [-1.0, 0.0]], cov)
    assert dof == 2
    np.testing.assert_allclose(chi2, 1.0, rtol=1e-3, err_msg="chi2 with a shared error")
    # the same difference with independent errors of the same size is significant
    chi2_indep, _, _ = homogeneity_chi2_joint([[1.0, 0.0], [-1.0, 0.0]], 1e-2 * np.eye(4))
    np.testing.assert_allclose(chi2_indep, 200.0, rtol=1e-9, err_msg="independent chi2")


def test_hac_meat_equals_the_direct_bartlett_sum():
    # the FFT long-run covariance against the textbook lag loop
    from forcestate.memory.stats import _hac_meat

    rng = np.random.default_rng(11)
    design = rng.normal(size=(500, 3))
    residual = np.convolve(rng.normal(size=520), np.ones(8) / 8, mode="valid")[:500]
    lags = 12
    scores = design * residual[:, None]
    direct = scores.T @ scores
    for lag in range(1, lags + 1):
        gamma = scores[lag:].T @ scores[:-lag]
        direct += (1.0 - lag / (lags + 1.0)) * (gamma + gamma.T)
    np.testing.assert_allclose(
        _hac_meat(design, residual, lags),
        direct,
        rtol=1e-10,
        atol=1e-12 * np.abs(direct).max(),
        err_msg="Bartlett long-run covariance of the scores",
    )


def test_cli_memory_dask_equals_serial(tmp_path, memory_records):
    pytest.importorskip("distributed")
    paths = []
    for i, rec in enumerate(memory_records):
        path = tmp_path / f"test{i}.npz"
        np.savez(path, time=rec.time, **{r.value: ch.data for r, ch in rec.channels.items()})
        paths.append(str(path))
    serial, tasks = tmp_path / "serial.json", tmp_path / "dask.json"
    assert main(["memory", *paths, "--mass", "1", "--json", str(serial), "--quiet"]) == 0
    assert main(["memory", *paths, "--mass", "1", "--json", str(tasks), "--dask", "--quiet"]) == 0
    expected, got = json.loads(serial.read_text()), json.loads(tasks.read_text())
    assert got["kind"] == expected["kind"]
    for mine, theirs in zip(got["tests"], expected["tests"], strict=True):
        for key in ("k_eff", "b_eff", "k_eff_stderr", "b_eff_stderr"):
            np.testing.assert_allclose(
                mine[key], theirs[key], rtol=1e-12, atol=0, err_msg=f"{theirs['file']} {key}"
            )


def test_one_hysteretic_record_is_undetermined_not_hysteretic():
    """B12: one record shows amplitude dependence, but rate independence (hysteresis) needs
    two test frequencies: the verdict says so instead of 'hysteretic' against its warning."""
    params, recs = bouc_wen_records([(3.0, 150.0)])
    result = analyse_memory(recs, mass=params.m)
    assert result.amplitude_test.significant and result.loss_stiffness.rate_test is None
    assert result.kind == "undetermined" and result.memory_detected, result.summary()
    assert any("two or more frequencies" in w for w in result.warnings), result.warnings
    assert not any("'none'" in w for w in result.warnings), result.warnings
    assert "memory: undetermined (chi-square tests at level 0.01, " in result.summary()


def test_one_memoryless_record_warns_that_none_cannot_rule_out_linear_memory():
    result = analyse_memory(records(PLAIN, 4, frequencies=(2.0,)), mass=MASS)
    assert result.kind == "none" and not result.memory_detected, result.summary()
    assert [w for w in result.warnings if w.startswith("a single record")], result.warnings


def _loss(amplitude_p, rate_p, significance=0.01):
    from forcestate.memory.loss import LossStiffnessCheck
    from forcestate.memory.stats import DependenceTest

    def test(name, p):
        return None if p is None else DependenceTest(name, 1.0, 1, p, p < significance)

    edges, cells = np.array([1e-4, 2e-4, 4e-4]), np.ones((2, 2))
    return LossStiffnessCheck(
        edges, cells, cells, test("loss_amplitude", amplitude_p), test("rate", rate_p), 0.0
    )


@pytest.mark.parametrize(
    ("loss", "reason"),
    [
        (_loss(1e-9, 1e-4), "rejects the rate-independent form"),
        (_loss(1e-9, None), "two or more frequencies"),
        (_loss(0.5, 0.5), "does not change with amplitude"),
        (_loss(None, None), "could not be compared"),
    ],
)
def test_amplitude_dependence_without_hysteresis_is_undetermined(loss, reason):
    """B12: 'hysteretic' only when the loss stiffness check shows it; otherwise the kind is
    undetermined and the one warning says why (no verdict against its own warning)."""
    from forcestate.memory.analysis import _decision
    from forcestate.memory.stats import DependenceTest

    amplitude = DependenceTest("amplitude", 300.0, 6, 1e-50, True)
    kind, warnings = _decision(None, amplitude, None, loss)
    assert kind == "undetermined", (kind, warnings)
    assert len(warnings) == 1 and reason in warnings[0], warnings
    confirmed = _loss(1e-9, 0.4)
    assert confirmed.rate_independent_hysteresis
    assert _decision(None, amplitude, None, confirmed) == ("hysteretic", [])


def test_cli_memory_records_the_options_it_used(tmp_path, capsys):
    """B12: the JSON records the significance level, the estimator asked for and each
    test's estimator options and estimation block; the one-record warning fits any answer."""
    _, recs = bouc_wen_records([(3.0, 150.0)])
    path = tmp_path / "one.npz"
    rec = recs[0]
    np.savez(path, time=rec.time, **{r.value: ch.data for r, ch in rec.channels.items()})
    out = tmp_path / "memory.json"
    argv = ["memory", str(path), "--mass", "1", "--significance", "0.02", "--json", str(out)]
    argv += ["--estimator", "observer", "--margin", "0.02"]
    assert main([*argv, "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "a single record tests amplitude dependence only" in err
    assert "means nothing" not in err, err
    data = json.loads(out.read_text())
    assert data["kind"] == "undetermined" and data["memory_detected"] is True
    options = data["options"]
    assert options["significance"] == 0.02 == data["statistics"]["significance"]
    assert options["estimator"] == "observer" and options["mass"] == 1.0
    assert not options["fit_mass"] and options["margin"] == 0.02
    assert options["amplitude_terms"] == ["preload", "k1", "b1", "k2", "k3", "b3"]
    test = data["tests"][0]
    assert test["estimator"] == "observer"
    np.testing.assert_allclose(
        test["estimator_options"]["test_frequency"],
        test["frequency_hz"],
        rtol=1e-12,
        err_msg="the observer's design frequency [Hz]",
    )
    assert test["estimation"]["estimator"] == "observer" and test["estimation"]["gains"]
