"""Mass fit, HAC uncertainty, error analysis and warnings."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from forcestate.errors import InputError
from forcestate.excitation import modulated_sine
from forcestate.fit.uncertainty import (
    Uncertainty,
    andrews_bandwidth,
    batch_bounds,
    batch_means_from_sums,
    batch_means_uncertainty,
    hac_uncertainty,
    mass_sensitivity,
)
from forcestate.pipeline import identify
from forcestate.simulate import measure, simulate

MASS = 0.9
CUBIC = {"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10}
FRICTION = {"k1": 1.0e5, "b1": 20.0, "f_f": 5.0}
NOISE = {"force": 0.01, "acceleration": 0.01, "displacement": 0.01}


@pytest.fixture(scope="module")
def excitation():
    return modulated_sine(10.0, 100.0, 60, 2000.0)


@pytest.mark.parametrize("truth", [CUBIC, FRICTION], ids=["cubic", "friction"])
def test_fit_mass_clean_within_half_percent(excitation, truth):
    sim = simulate(truth, MASS, excitation.force, excitation.sample_rate)
    result = identify(measure(sim), fit_mass=True, terms=tuple(truth))
    np.testing.assert_allclose(result.model.mass.value, MASS, rtol=0.005, atol=0.0)
    assert result.model.mass.stderr is not None and not result.model.mass.fixed


@pytest.mark.parametrize("truth", [CUBIC, FRICTION], ids=["cubic", "friction"])
def test_fit_mass_noisy_within_two_percent(excitation, truth):
    sim = simulate(truth, MASS, excitation.force, excitation.sample_rate)
    recording = measure(sim, noise=NOISE, rng=np.random.default_rng(3))
    result = identify(recording, fit_mass=True, terms=tuple(truth))
    np.testing.assert_allclose(result.model.mass.value, MASS, rtol=0.02, atol=0.0)


def test_json_shape_and_error_analysis(excitation):
    sim = simulate(CUBIC, MASS, excitation.force, excitation.sample_rate)
    recording = measure(sim, noise=NOISE, rng=np.random.default_rng(1))
    result = identify(recording, mass=MASS, terms="k1,b1,k3")
    data = result.to_dict()
    k1 = data["parameters"]["k1"]
    assert set(k1) >= {"value", "stderr", "ci95", "unit"}
    assert k1["ci95"][0] < k1["value"] < k1["ci95"][1]
    assert "k3" in data["uncertainty"]["correlations"]["k1"]
    analysis = data["error_analysis"]
    # RMS(M x'') / RMS(F) from the simulator's true acceleration and force; 2 % for the
    # 1 % channel noise and the rows the fit leaves out
    np.testing.assert_allclose(
        analysis["inertial_force_ratio"],
        np.sqrt(np.mean((MASS * sim.acceleration) ** 2) / np.mean(sim.force**2)),
        rtol=0.02,
        atol=0,
        err_msg="inertial / applied force (RMS)",
    )
    np.testing.assert_allclose(
        analysis["natural_frequency"]["value"],
        np.sqrt(CUBIC["k1"] / MASS) / (2 * np.pi),
        rtol=0.01,
        atol=0.0,
    )
    # F_T = F - M x'' is linear in M and the fit is linear in F_T, so refitting the same
    # states with M + 2 % moves every coefficient by exactly the propagated error (to the
    # rounding of the two fits: 1e-7 of each coefficient, far below its 1 % stderr)
    heavier = identify(
        recording, mass=1.02 * MASS, terms="k1,b1,k3", states=result.states, uncertainty=False
    )
    for name in ("k1", "b1", "k3"):
        np.testing.assert_allclose(
            analysis["propagated_mass_error"][name],
            heavier.parameters[name].value - result.parameters[name].value,
            rtol=0,
            atol=1e-7 * abs(result.parameters[name].value),
            err_msg=f"{name} change for a +2 % mass error [{result.parameters[name].unit}]",
        )
    assert analysis["propagated_mass_error"]["k1"] > 0  # a heavier mass, a stiffer spring
    assert "95 % interval" in result.summary()


def test_natural_frequency_warning():
    excitation = modulated_sine(40.0, 100.0, 40, 4000.0)
    sim = simulate({"k1": 1.0e5, "b1": 20.0}, MASS, excitation.force, excitation.sample_rate)
    result = identify(measure(sim), mass=MASS, terms="k1,b1")
    assert any("natural frequency" in w for w in result.warnings)


def test_mass_arguments_are_checked(excitation):
    sim = simulate(CUBIC, MASS, excitation.force, excitation.sample_rate)
    with pytest.raises(InputError):
        identify(measure(sim), terms="k1")
    with pytest.raises(InputError):
        identify(measure(sim), mass=MASS, fit_mass=True, terms="k1")


def test_hac_reduces_to_ols_for_white_residuals():
    rng = np.random.default_rng(5)
    n = 4000
    design = np.column_stack([np.ones(n), rng.standard_normal(n)])
    residual = rng.standard_normal(n)
    result = hac_uncertainty(
        design, residual, np.zeros(2), ("a", "b"), sample_index=np.arange(n), n_total=n
    )
    ols = np.sqrt(np.diag(np.linalg.inv(design.T @ design)))
    np.testing.assert_allclose(result.stderr, ols, rtol=0.1, atol=0.0)


def test_hac_widens_for_correlated_residuals():
    rng = np.random.default_rng(6)
    n = 4000
    white = rng.standard_normal(n)
    correlated = np.convolve(white, np.ones(20) / np.sqrt(20), mode="same")
    design = np.ones((n, 1))
    result = hac_uncertainty(
        design, correlated, np.zeros(1), ("a",), sample_index=np.arange(n), n_total=n
    )
    naive = np.std(correlated) / np.sqrt(n)
    assert result.stderr[0] > 2.5 * naive


def test_mass_sensitivity_of_a_linear_fit():
    rng = np.random.default_rng(2)
    x = rng.standard_normal(500)
    acceleration = -4.0 * x + 0.1 * rng.standard_normal(500)
    # F_T = F - M a with a = -4 x: dk/dM = 4 for the spring column
    sens = mass_sensitivity(x[:, None], acceleration)
    np.testing.assert_allclose(sens[0], 4.0, rtol=0.01, atol=0.0)


def _ar1(rng, n, rho):
    noise = rng.standard_normal(n)
    out = np.empty(n)
    out[0] = noise[0]
    for i in range(1, n):
        out[i] = rho * out[i - 1] + np.sqrt(1 - rho**2) * noise[i]
    return out


def test_batch_means_intervals_cover_with_correlated_residuals():
    rng = np.random.default_rng(11)
    n, runs, slope = 3000, 300, 2.0
    hits_batch, hits_white = [], []
    for _ in range(runs):
        x = np.sin(np.linspace(0, 40 * np.pi, n)) + 0.3 * _ar1(rng, n, 0.99)
        y = slope * x + _ar1(rng, n, 0.9)
        design = x[:, None]
        beta = np.linalg.lstsq(design, y, rcond=None)[0]
        residual = y - design @ beta
        index = np.arange(n)
        batch = batch_means_uncertainty(
            design, residual, beta, ("s",), sample_index=index, n_total=n
        )
        white = hac_uncertainty(
            design, residual, beta, ("s",), sample_index=index, n_total=n, bandwidth=0
        )
        hits_batch.append(batch.ci95[0, 0] <= slope <= batch.ci95[0, 1])
        hits_white.append(white.ci95[0, 0] <= slope <= white.ci95[0, 1])
    assert 0.91 <= np.mean(hits_batch) <= 0.985, f"batch-means coverage {np.mean(hits_batch)}"
    assert np.mean(hits_white) < 0.8, "white-noise intervals should under-cover here"
    assert batch.method == "batch-means" and batch.critical > 1.96


def test_covariance_option_is_checked_and_reported(excitation):
    sim = simulate(CUBIC, MASS, excitation.force, excitation.sample_rate)
    recording = measure(sim, noise=NOISE, rng=np.random.default_rng(5))
    with pytest.raises(InputError, match="covariance"):
        identify(recording, mass=MASS, terms=tuple(CUBIC), covariance="bootstrap")
    result = identify(recording, mass=MASS, terms=tuple(CUBIC), covariance="hac")
    assert result.uncertainty.method == "hac"
    assert result.to_dict()["options"]["covariance"] == "hac"


def test_smoother_response_is_the_gain_of_the_smoother_run_on_a_tone():
    """The designed gain against the smoother itself, run in time on a noise-free tone."""
    from forcestate.estimation.smoother import run_smoother, smoother_gains
    from forcestate.fit.consistency import smoother_response

    fs, n = 1000.0, 100_000
    t = np.arange(n) / fs
    middle = slice(n // 4, 3 * n // 4)
    for noise in ({"displacement": 1e-6, "acceleration": 1e-2}, {"acceleration": 1e-2}):
        gains = smoother_gains(fs, noise, 1e3, bias_frequency=0.05, drift_frequency=0.1)
        for f in (10.0, 90.0):
            w = 2 * np.pi * f
            true = {
                "displacement": np.sin(w * t),
                "velocity": w * np.cos(w * t),
                "acceleration": -w * w * np.sin(w * t),
            }
            run = run_smoother(gains, **{name: true[name] for name in noise})
            designed = smoother_response(gains, np.array([w]))
            for name, values in true.items():
                measured = np.dot(run[name][middle], values[middle]) / np.dot(
                    values[middle], values[middle]
                )
                np.testing.assert_allclose(
                    1.0 - np.real(designed[name][0]),
                    1.0 - measured,
                    rtol=1e-6,
                    atol=1e-12,
                    err_msg=f"shrinkage of {name} at {f} Hz with {sorted(noise)}",
                )
    assert 1.0 - measured > 1e-9  # the acceleration is shrunk a little: the test can fail


def _measured_curvature(recording, states, snr_floor=1e3):
    """c of 1 - G = c omega^2 measured from whole-record spectra: Re(S_est S_raw*) / |S_raw|^2."""
    omegas, ratios, weights = [], [], []
    for channel in ("displacement", "acceleration"):
        trim = states.settle_samples
        raw = getattr(recording, channel)[trim:-trim]
        estimate = getattr(states, channel)[trim:-trim]
        window = np.hanning(raw.size)
        spec_raw = np.fft.rfft((raw - raw.mean()) * window)
        spec_est = np.fft.rfft((estimate - estimate.mean()) * window)
        power = np.abs(spec_raw) ** 2
        floor = np.median(power[power.size // 2 :])
        strong = power > snr_floor * floor
        strong[0] = False
        omegas.append(2 * np.pi * np.fft.rfftfreq(raw.size, 1 / states.sample_rate)[strong])
        ratios.append(np.real(spec_est[strong] * np.conj(spec_raw[strong])) / power[strong])
        weights.append(power[strong] / floor)
    w, r, snr = (np.concatenate(v) for v in (omegas, ratios, weights))
    return np.sum(snr * w**2 * (1 - r)) / np.sum(snr * w**4), w.max()


def test_designed_band_gain_agrees_with_the_gain_measured_from_spectra():
    """The designed gain against the one measured on the data (the former method)."""
    from forcestate.estimation import estimate_states
    from forcestate.fit.consistency import band_gain
    from forcestate.recording import Recording

    rng = np.random.default_rng(8)
    fs, n = 1000.0, 60_000
    t = np.arange(n) / fs
    tones = [(10.0, 1e-3), (30.0, 3e-5), (50.0, 3e-6), (70.0, 5e-7)]  # a cubic joint's harmonics
    x = sum(a * np.sin(2 * np.pi * f * t) for f, a in tones)
    a = sum(-a * (2 * np.pi * f) ** 2 * np.sin(2 * np.pi * f * t) for f, a in tones)
    for noise in (0.01, 0.001):
        recording = Recording.from_arrays(
            sample_rate=fs,
            force=x,
            displacement=x + noise * 1e-3 * rng.standard_normal(n),
            acceleration=a + noise * np.std(a) * rng.standard_normal(n),
        )
        states = estimate_states(recording, "smoother")
        gain = band_gain(recording, states)
        assert gain is not None
        curvature, edge = _measured_curvature(recording, states)
        np.testing.assert_allclose(
            gain.curvature, curvature, rtol=0.01, atol=0.0, err_msg=f"c at {noise:.0%} noise"
        )
        np.testing.assert_allclose(
            gain.omega_max, edge, rtol=0.01, atol=0.0, err_msg=f"band edge at {noise:.0%} noise"
        )
        assert gain.curvature > 1e-9  # a shrinkage to restore: the test can fail


def test_restore_states_undoes_a_quadratic_shrinkage():
    from forcestate.estimation import States
    from forcestate.fit.consistency import BandGain, restore_states

    fs, n, curvature = 2000.0, 12000, 5e-8
    t = np.arange(n) / fs
    tones = [(10.0, 1.0), (30.0, 0.05), (50.0, 0.02)]
    x = sum(a * np.sin(2 * np.pi * f * t) for f, a in tones)
    shrunk = sum(
        a * (1 - curvature * (2 * np.pi * f) ** 2) * np.sin(2 * np.pi * f * t) for f, a in tones
    )
    states = States(shrunk, shrunk, shrunk, fs, "smoother", ("displacement",), settle_samples=50)
    gain = BandGain(curvature, 2 * np.pi * 50.0, 3, ("displacement",))
    restored = restore_states(states, gain)
    middle = slice(500, n - 500)
    np.testing.assert_allclose(
        restored.displacement[middle], x[middle], rtol=0.0, atol=2e-6, err_msg="restored x"
    )
    assert np.max(np.abs(shrunk[middle] - x[middle])) > 1e-4  # the test can fail


# --- the estimators against textbook formulas written out plainly -------------------------


def _scores_problem(seed=0, n=400, k=3):
    rng = np.random.default_rng(seed)
    jacobian = rng.normal(size=(n, k)) * np.array([1e-3, 5e-2, 1e-9])[:k]  # m, m/s, m^3
    residual = np.convolve(rng.normal(size=n + 9), np.ones(10) / 10, mode="valid")  # N
    index = np.sort(rng.choice(n + 50, size=n, replace=False))
    return jacobian, residual, index, n + 50


def _textbook_newey_west(jacobian, residual, index, n_total, bandwidth):
    """(J^T J)^-1 [sum_|l|<=L (1 - |l|/(L+1)) Gamma_l] (J^T J)^-1, scores on the time axis."""
    scores = np.zeros((n_total, jacobian.shape[1]))
    scores[index] = jacobian * residual[:, None]
    meat = scores.T @ scores
    for lag in range(1, bandwidth + 1):
        gamma = scores[lag:].T @ scores[:-lag]
        meat += (1 - lag / (bandwidth + 1)) * (gamma + gamma.T)
    bread = np.linalg.inv(jacobian.T @ jacobian)
    return bread @ meat @ bread


@pytest.mark.parametrize("bandwidth", [0, 1, 7])
def test_hac_equals_the_textbook_newey_west(bandwidth):
    jacobian, residual, index, n_total = _scores_problem()
    got = hac_uncertainty(
        jacobian,
        residual,
        np.ones(3),
        ("k1", "b1", "k3"),
        sample_index=index,
        n_total=n_total,
        bandwidth=bandwidth,
    )
    expected = _textbook_newey_west(jacobian, residual, index, n_total, bandwidth)
    scale = np.sqrt(np.outer(np.diag(expected), np.diag(expected)))  # per-parameter units
    np.testing.assert_allclose(
        got.covariance / scale,
        expected / scale,
        rtol=0,
        atol=1e-10,
        err_msg="HAC covariance / (stderr_i stderr_j)",
    )
    assert got.bandwidth == bandwidth and got.method == "hac"
    np.testing.assert_allclose(
        got.critical, 1.959963984540054, rtol=1e-15, atol=0, err_msg="normal 97.5 % quantile"
    )


def test_andrews_bandwidth_is_the_ar1_plug_in():
    rng = np.random.default_rng(5)
    n, rho = 5000, 0.8
    column = np.zeros(n)
    for t in range(1, n):
        column[t] = rho * column[t - 1] + rng.normal()
    a, b = column[1:], column[:-1]
    r = (a @ b) / (b @ b)
    s2 = np.mean((a - r * b) ** 2)
    alpha = (4 * r**2 * s2**2 / ((1 - r) ** 6 * (1 + r) ** 2)) / (s2**2 / (1 - r) ** 4)
    expected = int(min(np.ceil(1.1447 * (alpha * n) ** (1 / 3)), n // 4))  # Andrews (1991)
    assert andrews_bandwidth(column[:, None]) == expected
    assert andrews_bandwidth(np.zeros((50, 2))) == 0  # no score: no correlation to cover
    # two columns: the plug-in weighs each column's AR(1) by its innovation variance
    other = 3.0 * rng.normal(size=n)
    num = den = 0.0
    for col in (column, other):
        a, b = col[1:], col[:-1]
        r = (a @ b) / (b @ b)
        s2 = np.mean((a - r * b) ** 2)
        num += 4 * r**2 * s2**2 / ((1 - r) ** 6 * (1 + r) ** 2)
        den += s2**2 / (1 - r) ** 4
    expected = int(min(np.ceil(1.1447 * (num / den * n) ** (1 / 3)), n // 4))
    assert andrews_bandwidth(np.column_stack([column, other])) == expected
    # a strongly correlated short series is capped at n / 4
    assert andrews_bandwidth(np.cumsum(rng.normal(size=(40, 1)), axis=0)) == 10


@pytest.mark.parametrize("n_batches", [30, 4])
def test_batch_means_equal_the_textbook_formula(n_batches):
    from scipy.stats import t as student_t

    jacobian, residual, index, n_total = _scores_problem(seed=2)
    names = ("k1", "b1", "k3")
    values = np.array([1e5, 20.0, 3e10])
    got = batch_means_uncertainty(
        jacobian,
        residual,
        values,
        names,
        sample_index=index,
        n_total=n_total,
        n_batches=n_batches,
    )
    count = min(n_batches, index.size // 8)
    edges = np.ceil(np.linspace(0, n_total, count + 1))
    sums = np.array(
        [
            (jacobian * residual[:, None])[(index >= lo) & (index < hi)].sum(axis=0)
            for lo, hi in itertools.pairwise(edges)
        ]
    )
    centred = sums - sums.mean(axis=0)
    bread = np.linalg.inv(jacobian.T @ jacobian)
    expected = bread @ (count / (count - 1) * centred.T @ centred) @ bread
    se = np.sqrt(np.diag(expected))
    np.testing.assert_allclose(
        got.covariance / np.outer(se, se),
        expected / np.outer(se, se),
        rtol=0,
        atol=1e-10,
        err_msg="batch-means covariance / (stderr_i stderr_j)",
    )
    np.testing.assert_allclose(got.stderr, se, rtol=1e-10, atol=0, err_msg="stderr [SI]")
    critical = student_t.ppf(0.975, count - 1)
    np.testing.assert_allclose(got.critical, critical, rtol=1e-12, atol=0, err_msg="t quantile")
    np.testing.assert_allclose(
        got.ci95,
        np.column_stack([values - critical * se, values + critical * se]),
        rtol=1e-12,
        atol=0,
        err_msg="95 % intervals [SI]",
    )
    assert got.method == "batch-means" and got.bandwidth == round(n_total / count)
    np.testing.assert_allclose(
        got.correlation, expected / np.outer(se, se), rtol=0, atol=1e-10, err_msg="correlation"
    )
    stderr, (low, high) = got.of("b1")
    assert (stderr, low, high) == (got.stderr[1], got.ci95[1, 0], got.ci95[1, 1])
    data = got.to_dict()
    assert data["method"] == "batch-means" and data["critical_value"] == got.critical
    assert data["bandwidth_samples"] == got.bandwidth
    assert data["correlations"]["k1"] == {"b1": got.correlation[0, 1], "k3": got.correlation[0, 2]}
    assert f"{got.bandwidth}-sample batches, t quantile {critical:.3f}" in got.summary()
    # the streamed form from J^T J and the batch score sums is the same estimator
    streamed = batch_means_from_sums(
        jacobian.T @ jacobian, sums, values, names, n_used=index.size, n_total=n_total
    )
    np.testing.assert_allclose(
        streamed.covariance / np.outer(se, se),
        expected / np.outer(se, se),
        rtol=0,
        atol=1e-10,
        err_msg="batch means from sums",
    )
    assert streamed.critical == got.critical and streamed.bandwidth == got.bandwidth


def test_batch_bounds_and_strong_correlations():
    np.testing.assert_array_equal(
        batch_bounds(100, 100, 30), [0, 9, 17, 25, 34, 42, 50, 59, 67, 75, 84, 92, 100]
    )
    np.testing.assert_array_equal(batch_bounds(10, 3, 30), [0, 5, 10])  # at least 2
    cov = np.array([[1.0, 0.95, 0.0], [0.95, 1.0, 0.0], [0.0, 0.0, 4.0]])
    u = Uncertainty(("k1", "k3", "b1"), np.zeros(3), cov, 12)
    assert u.summary() == (
        "uncertainty: HAC (Newey-West, L = 12 samples); strong correlations: k1~k3 +0.950"
    )
    zero = Uncertainty(("k1", "b1"), np.zeros(2), np.diag([1.0, 0.0]), 1)
    assert np.isnan(zero.correlation[0, 1]) and zero.stderr[1] == 0.0
    assert Uncertainty(("k1",), np.zeros(1), -np.eye(1), 1).stderr[0] == 0.0


def test_mass_sensitivity_is_minus_the_regression_of_the_acceleration():
    rng = np.random.default_rng(8)
    jacobian = rng.normal(size=(300, 3)) * np.array([1e-3, 5e-2, 1e-9])
    acceleration = rng.normal(size=300) * 40.0  # m/s^2
    expected = -np.linalg.solve(jacobian.T @ jacobian, jacobian.T @ acceleration)
    np.testing.assert_allclose(
        mass_sensitivity(jacobian, acceleration),
        expected,
        rtol=1e-9,
        atol=0,
        err_msg="d(parameter)/dM [SI per kg]",
    )
    with_zero = np.column_stack([jacobian, np.zeros(300)])
    assert mass_sensitivity(with_zero, acceleration)[3] == 0.0


@pytest.mark.parametrize("truth", [CUBIC, FRICTION], ids=["cubic", "friction"])
def test_fitted_mass_equals_lstsq_of_the_scipy_filtered_design(excitation, truth):
    """The fitted mass (per-chunk statistics of the band-filtered design) against an
    independent reference: scipy's butter + sosfiltfilt on [columns | x''] and F with the
    unused samples zeroed first (the rows where the equation holds, ``band_filter``), and a
    column-scaled ``numpy.linalg.lstsq`` on the used samples."""
    from scipy import signal

    from forcestate.signals import power_frequency
    from forcestate.terms import StateData, design_matrix

    sim = simulate(truth, MASS, excitation.force, excitation.sample_rate)
    recording = measure(sim, noise=NOISE, rng=np.random.default_rng(4))
    result = identify(recording, fit_mass=True, terms=tuple(truth))
    states, used, fs = result.states, result.used, recording.sample_rate
    cutoff = 10.0 * power_frequency(recording.force, fs, 0.99)
    sos = signal.butter(4, cutoff, fs=fs, output="sos")
    state = StateData(states.displacement, states.velocity, fs)
    design = np.column_stack([design_matrix(tuple(truth), state), states.acceleration])
    start = states.settle_samples
    keep = used[start:]
    design[start:] = signal.sosfiltfilt(sos, design[start:] * keep[:, None], axis=0)
    force = np.array(recording.force, dtype=float)
    force[start:] = signal.sosfiltfilt(sos, force[start:] * keep)
    rows = design[used]
    scale = np.sqrt(np.mean(rows**2, axis=0))
    solution = np.linalg.lstsq(rows / scale, force[used], rcond=None)[0] / scale
    fitted = [result.model.parameters[name].value for name in truth]
    np.testing.assert_allclose(
        fitted, solution[:-1], rtol=1e-9, atol=0, err_msg=f"coefficients {tuple(truth)} [SI]"
    )
    np.testing.assert_allclose(
        result.model.mass.value, solution[-1], rtol=1e-9, atol=0, err_msg="mass [kg]"
    )
