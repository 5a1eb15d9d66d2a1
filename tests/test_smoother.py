"""The steady-state Kalman filter + RTS smoother (issue 3)."""

from itertools import combinations, pairwise

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from forcestate.errors import InputError
from forcestate.estimation import design_smoother, run_smoother, smooth_chunks, smoother_gains
from forcestate.estimation.smoother import CHANNELS
from forcestate.excitation import modulated_sine
from forcestate.pipeline import identify
from forcestate.simulate import measure, simulate

SAMPLE_RATE = 1000.0


def _rms(values):
    return float(np.sqrt(np.mean(np.square(values))))


def _motion(n_samples=8000, seed=0):
    """Two-tone motion [m], [m/s], [m/s^2] and noisy measurements (1 % of each RMS)."""
    time = np.arange(n_samples) / SAMPLE_RATE
    amplitudes, omegas = (1e-3, 2e-4), (2 * np.pi * 5.0, 2 * np.pi * 23.0)
    x = sum(a * np.sin(w * time) for a, w in zip(amplitudes, omegas, strict=True))
    v = sum(a * w * np.cos(w * time) for a, w in zip(amplitudes, omegas, strict=True))
    acc = sum(-a * w**2 * np.sin(w * time) for a, w in zip(amplitudes, omegas, strict=True))
    truth = {"displacement": x, "velocity": v, "acceleration": acc}
    rng = np.random.default_rng(seed)
    noise = {name: 0.01 * _rms(values) for name, values in truth.items()}
    measured = {
        name: values + noise[name] * rng.standard_normal(n_samples)
        for name, values in truth.items()
    }
    return truth, measured, noise


def _reference_smoother(gains, measurements):
    """Textbook time-varying Kalman filter + RTS smoother on the designed model."""
    y = np.vstack([measurements[name] for name in gains.channels]).T
    return _textbook_rts(
        gains.transition,
        gains.process_covariance,
        gains.observation,
        np.diag(np.square(gains.noise_std)),
        y,
        100.0 * gains.predicted_covariance,
    ).T


@pytest.mark.parametrize("channels", [("displacement", "acceleration"), ("displacement",)])
def test_steady_state_smoother_equals_time_varying_rts(channels):
    truth, measured, noise = _motion()
    gains = smoother_gains(
        SAMPLE_RATE, {name: noise[name] for name in channels}, 1e2, bias_frequency=2.0
    )
    fast = run_smoother(gains, **{name: measured[name] for name in channels})
    reference = _reference_smoother(gains, measured)
    start = 4000  # the time-varying filter's start-up transient has decayed by here
    for i, name in enumerate(CHANNELS):
        np.testing.assert_allclose(
            fast[name][start:],
            reference[i, start:],
            rtol=0,
            atol=1e-8 * _rms(truth[name]),
            err_msg=name,
        )


def test_constant_bias_leaves_no_steady_state_error():
    gains = smoother_gains(
        SAMPLE_RATE, {"displacement": 1e-5, "acceleration": 1e-2}, 1e2, bias_frequency=1.0
    )
    n_samples, bias = 20000, 0.3
    out = run_smoother(
        gains, displacement=np.zeros(n_samples), acceleration=np.full(n_samples, bias)
    )
    middle = slice(n_samples // 4, -n_samples // 4)
    np.testing.assert_allclose(
        out["displacement"][middle], 0.0, rtol=0, atol=1e-12, err_msg="displacement"
    )
    np.testing.assert_allclose(out["velocity"][middle], 0.0, rtol=0, atol=1e-10, err_msg="velocity")
    np.testing.assert_allclose(
        out["acceleration"][middle], 0.0, rtol=0, atol=1e-9, err_msg="acceleration"
    )
    np.testing.assert_allclose(out["bias"][middle], bias, rtol=1e-9, atol=0, err_msg="bias")


SUBSETS = [c for k in (1, 2, 3) for c in combinations(CHANNELS, k)]


@pytest.mark.parametrize("channels", SUBSETS, ids=["+".join(c) for c in SUBSETS])
def test_every_sensor_subset(channels):
    truth, measured, _ = _motion(n_samples=6000, seed=3)
    gains = design_smoother(
        SAMPLE_RATE,
        bias_frequency=0.5,
        drift_frequency=1.0,
        **{name: measured[name] for name in channels},
    )
    assert gains.channels == channels
    assert set(gains.estimated) == {*channels, "jerk_intensity"}
    out = run_smoother(gains, **{name: measured[name] for name in channels})
    keep = slice(1000, -1000)
    for name in CHANNELS:
        error = _rms(out[name][keep] - truth[name][keep]) / _rms(truth[name])
        assert error < 0.06, f"{name} error {error:.3g} from {channels}"
    assert all(value > 0 for value in gains.std.values())


@pytest.mark.parametrize("channels", [("displacement", "acceleration"), ("acceleration",)])
def test_chunked_equals_unchunked(channels):
    _, measured, noise = _motion(n_samples=7000, seed=5)
    gains = smoother_gains(
        SAMPLE_RATE,
        {name: noise[name] for name in channels},
        1e2,
        bias_frequency=1.0,
        drift_frequency=1.0,
    )
    data = {name: measured[name] for name in channels}
    whole = run_smoother(gains, **data)
    edges = [0, 5, 1200, 1201, 4000, 7000]
    chunks = [{name: values[a:b] for name, values in data.items()} for a, b in pairwise(edges)]
    seen = []
    for index, result in smooth_chunks(gains, chunks):
        seen.append(index)
        for name in CHANNELS:
            piece = whole[name][edges[index] : edges[index + 1]]
            np.testing.assert_allclose(
                result[name], piece, rtol=0, atol=1e-12 * _rms(whole[name]), err_msg=name
            )
    assert seen == [4, 3, 2, 1, 0]


def test_identification_from_displacement_and_force_only():
    mass, truth = 1.0, {"k1": 1e4, "b1": 2.0, "k3": 1e10}
    f0 = np.sqrt(truth["k1"] / mass) / (2 * np.pi)
    excitation = modulated_sine(f0 / 6, 10.0, 20, 100 * f0 / 6)
    simulation = simulate(truth, mass, excitation.force, excitation.sample_rate)
    recording = measure(simulation, roles=("force", "displacement"))
    result = identify(recording, mass=mass, terms="k1,b1,k3", estimator="smoother")
    assert result.states.estimator == "smoother"
    assert result.states.velocity_std is not None
    for name, value in truth.items():
        np.testing.assert_allclose(
            result.parameters[name].value, value, rtol=5e-3, atol=0, err_msg=name
        )


def test_bad_inputs_raise_input_errors():
    with pytest.raises(InputError):
        smoother_gains(SAMPLE_RATE, {}, 1.0)
    with pytest.raises(InputError):
        smoother_gains(SAMPLE_RATE, {"displacement": 1e-6, "force": 1.0}, 1.0)
    with pytest.raises(InputError):
        smoother_gains(-1.0, {"displacement": 1e-6}, 1.0)
    gains = smoother_gains(SAMPLE_RATE, {"displacement": 1e-6}, 1.0)
    with pytest.raises(InputError):
        run_smoother(gains, acceleration=np.zeros(100))
    with pytest.raises(InputError):
        design_smoother(SAMPLE_RATE)


def test_mass_from_displacement_and_force_only():
    mass, truth = 1.0, {"k1": 1e4, "b1": 2.0, "k3": 1e10}
    f0 = np.sqrt(truth["k1"] / mass) / (2 * np.pi)
    excitation = modulated_sine(f0 / 6, 10.0, 20, 100 * f0 / 6)
    simulation = simulate(truth, mass, excitation.force, excitation.sample_rate)
    recording = measure(simulation, roles=("force", "displacement"))
    result = identify(recording, fit_mass=True, terms="k1,b1,k3")
    assert result.states.estimator == "smoother"
    np.testing.assert_allclose(result.model.mass.value, mass, rtol=1e-2, atol=0, err_msg="mass")
    for name, value in truth.items():
        np.testing.assert_allclose(
            result.parameters[name].value, value, rtol=5e-3, atol=0, err_msg=name
        )


def test_the_block_size_changes_nothing():
    """The forward pass carries its state from block to block: any block size gives the
    same arithmetic, and so the same states to the last bit."""
    _, measured, noise = _motion(n_samples=50000, seed=7)
    channels = ("displacement", "acceleration")
    gains = smoother_gains(
        SAMPLE_RATE, {name: noise[name] for name in channels}, 1e2, bias_frequency=1.0
    )
    data = {name: measured[name] for name in channels}
    small = run_smoother(gains, block_size=777, **data)
    whole = run_smoother(gains, block_size=10**6, **data)
    for name in (*CHANNELS, "bias"):
        np.testing.assert_allclose(small[name], whole[name], rtol=0, atol=0, err_msg=name)


def test_doubling_dare_equals_the_schur_solution():
    from scipy import linalg

    from forcestate.estimation.smoother_design import _doubling_dare

    gains = smoother_gains(
        SAMPLE_RATE, {"displacement": 1e-5, "acceleration": 1e-2}, 1e2, bias_frequency=1.0
    )
    modal = gains._modal
    f, h = modal["transition"], modal["observation"]
    scale = np.diag(1.0 / modal["scale"])
    q = scale @ gains.process_covariance @ scale
    r = np.diag(np.diag(modal["innovation"] - h @ modal["predicted"] @ h.T))
    schur = linalg.solve_discrete_are(f.T, h.T, q, r)
    doubling = _doubling_dare(f.T, h.T, q, r)
    np.testing.assert_allclose(
        doubling, schur, rtol=0, atol=1e-9 * np.max(np.abs(schur)), err_msg="DARE"
    )


def test_acceleration_only_design_survives_a_wide_noise_scale():
    # the drift pseudo-measurement is decades noisier than the accelerometer: the Schur DARE
    # fails on some of these intensities, the doubling fallback does not
    for log_q in np.arange(0.0, 4.01, 0.25):
        gains = smoother_gains(
            SAMPLE_RATE, {"acceleration": 0.03}, 9e-3 * 10.0**log_q, drift_frequency=1.0
        )
        assert np.all(np.isfinite(gains.smoothed_covariance)), log_q


def _textbook_white_jerk(sample_rate, jerk_intensity, channels, noise_std):
    """F, Q, H, R of the white-jerk kinematic model (x, x', x''), written from the textbook
    (Bar-Shalom, Li & Kirubarajan 2001, sec. 6.3.3: the discretised Wiener-process
    acceleration model), independent of smoother_design."""
    h = 1.0 / sample_rate
    f = np.array([[1.0, h, h * h / 2], [0.0, 1.0, h], [0.0, 0.0, 1.0]])
    q = jerk_intensity * np.array(
        [
            [h**5 / 20, h**4 / 8, h**3 / 6],
            [h**4 / 8, h**3 / 3, h**2 / 2],
            [h**3 / 6, h**2 / 2, h],
        ]
    )
    rows = {"displacement": 0, "velocity": 1, "acceleration": 2}
    obs = np.eye(3)[[rows[name] for name in channels]]
    r = np.diag(np.square([noise_std[name] for name in channels]))
    return f, q, obs, r


def _textbook_rts(f, q, obs, r, y, prior):
    """Time-varying Kalman filter and RTS smoother, one sample at a time."""
    n = f.shape[0]
    mean, cov = np.zeros(n), prior
    filtered, filtered_cov, predicted, predicted_cov = [], [], [], []
    for sample in y:
        predicted.append(mean)
        predicted_cov.append(cov)
        gain = cov @ obs.T @ np.linalg.inv(obs @ cov @ obs.T + r)
        mean = mean + gain @ (sample - obs @ mean)
        cov = (np.eye(n) - gain @ obs) @ cov
        filtered.append(mean)
        filtered_cov.append(cov)
        mean, cov = f @ mean, f @ cov @ f.T + q
    smoothed = [filtered[-1]]
    for k in range(len(y) - 2, -1, -1):
        g = filtered_cov[k] @ f.T @ np.linalg.inv(predicted_cov[k + 1])
        smoothed.append(filtered[k] + g @ (smoothed[-1] - predicted[k + 1]))
    return np.array(smoothed[::-1])


@settings(max_examples=12, deadline=None)
@given(
    sample_rate=st.sampled_from([200.0, 1000.0, 5000.0]),
    log_bandwidth=st.floats(np.log10(0.02), np.log10(0.1)),
    channels=st.sampled_from(
        [
            ("displacement",),
            ("displacement", "velocity"),
            ("displacement", "acceleration"),
            ("displacement", "velocity", "acceleration"),
        ]
    ),
    noise_ratio=st.floats(0.003, 0.03),
    seed=st.integers(0, 2**31 - 1),
)
def test_smoother_equals_a_textbook_rts_on_random_models(
    sample_rate, log_bandwidth, channels, noise_ratio, seed
):
    """Random sample rates, jerk intensities, noise levels and channel sets, no bias state."""
    from scipy.linalg import solve_discrete_are

    rng = np.random.default_rng(seed)
    n = 3000
    time = np.arange(n) / sample_rate
    omegas = 2 * np.pi * sample_rate * rng.uniform(0.001, 0.02, 3)
    amplitudes = 1e-3 * rng.uniform(0.2, 1.0, 3)
    phases = rng.uniform(0, 2 * np.pi, 3)
    x = sum(a * np.sin(w * time + p) for a, w, p in zip(amplitudes, omegas, phases, strict=True))
    v = sum(
        a * w * np.cos(w * time + p) for a, w, p in zip(amplitudes, omegas, phases, strict=True)
    )
    acc = -sum(
        a * w**2 * np.sin(w * time + p) for a, w, p in zip(amplitudes, omegas, phases, strict=True)
    )
    truth = {"displacement": x, "velocity": v, "acceleration": acc}
    noise = {name: noise_ratio * _rms(truth[name]) for name in channels}
    measured = {name: truth[name] + noise[name] * rng.standard_normal(n) for name in channels}
    # the jerk intensity that puts the filter's bandwidth near the chosen fraction of fs
    omega_b = 2 * np.pi * sample_rate * 10**log_bandwidth
    jerk = noise["displacement"] ** 2 * omega_b**6 / sample_rate
    gains = smoother_gains(sample_rate, noise, jerk, bias_state=False)
    fast = run_smoother(gains, **measured)
    f, q, obs, r = _textbook_white_jerk(sample_rate, jerk, channels, noise)
    prior = solve_discrete_are(f.T, obs.T, q, r)  # steady-state predicted covariance
    reference = _textbook_rts(f, q, obs, r, np.column_stack([measured[c] for c in channels]), prior)
    # 1250 samples from either end the transients of the two filters' different initial
    # means have decayed (found by hypothesis: 1.7e-7 of the RMS still left at 500 samples
    # for a 6 Hz bandwidth at 200 Hz with x and x' measured)
    middle = slice(n // 2 - 250, n // 2 + 250)
    for i, name in enumerate(CHANNELS):
        np.testing.assert_allclose(
            fast[name][middle],
            reference[middle, i],
            rtol=0,
            atol=1e-7 * _rms(truth[name]),
            err_msg=f"{name} [SI], channels {channels}",
        )


def test_welch_density_is_scipy_welch_and_bounded_on_long_records():
    from scipy import signal

    from forcestate.signals import welch_density

    rng = np.random.default_rng(3)
    for n, segment in ((5000, 256), (4001, 65)):
        values = rng.standard_normal(n) + np.linspace(0.0, 3.0, n)
        freqs, density = welch_density(values, 1000.0, segment)
        ref_freqs, ref_density = signal.welch(values, 1000.0, nperseg=segment, detrend="linear")
        np.testing.assert_array_equal(freqs, ref_freqs, err_msg="frequencies")
        np.testing.assert_allclose(
            density, ref_density, rtol=1e-12, atol=0.0, err_msg=f"density, {n} samples"
        )
    # a long white record: 256 of its 1953 segments still give its level within 2 %
    sigma = 0.3
    values = sigma * rng.standard_normal(1_000_000)
    _, density = welch_density(values, 1000.0, 1024)
    np.testing.assert_allclose(
        np.median(density[1:-1]) * 500.0, sigma**2, rtol=0.02, atol=0.0, err_msg="white level"
    )
