"""The jerk search's GCV score in the frequency domain (issue 13), against the time domain."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import linalg

from forcestate.estimation import design_smoother, run_smoother, smoother_gains
from forcestate.estimation import smoother_gcv as gcv
from forcestate.estimation.smoother_apply import _offsets, _scaled_inputs
from forcestate.estimation.smoother_design import _eigen_dare, scaled_model

FS = 1000.0
NOISE = {"displacement": 2e-6, "acceleration": 1e-2}
OPTIONS = {"bias_frequency": 0.5, "drift_frequency": 1.0}


def _multisine(n_samples: int, seed: int, channels=("displacement", "acceleration")):
    """Stationary random-phase multisine motion (1-40 Hz, ~0.3 mm) and noisy measurements."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_samples) / FS
    freqs = rng.uniform(1.0, 40.0, 25)
    phases = rng.uniform(0.0, 2 * np.pi, freqs.size)
    amps = 1e-4 / np.sqrt(freqs)
    w = 2 * np.pi * freqs
    arg = w[:, None] * t[None, :] + phases[:, None]
    truth = {
        "displacement": amps @ np.sin(arg),
        "velocity": (amps * w) @ np.cos(arg),
        "acceleration": -(amps * w * w) @ np.sin(arg) + 3e-3,  # a constant bias
    }
    noise = {"displacement": 2e-6, "velocity": 2e-4, "acceleration": 1e-2}
    return {
        name: truth[name] + noise[name] * rng.standard_normal(n_samples) for name in channels
    }, {name: noise[name] for name in channels}


def _time_domain_score(q, measured, noise):
    gains = smoother_gains(FS, noise, q, **OPTIONS)
    y = _scaled_inputs(gains, measured, offsets=_offsets(gains, [measured]))
    return gcv.time_domain_gcv(gains, y)


def _frequency_score(q, measured, noise):
    drift = "displacement" not in measured
    whitened = np.vstack(
        [(measured[k] - (np.mean(measured[k]) if drift else 0.0)) / noise[k] for k in noise]
    )
    trial = gcv.trial_design(scaled_model(FS, noise, q, **OPTIONS))
    return gcv.frequency_gcv(trial, gcv.segment_spectrum(whitened))


@pytest.mark.parametrize(
    "channels", [("displacement", "acceleration"), ("displacement",), ("velocity", "acceleration")]
)
def test_frequency_gcv_equals_the_time_domain_gcv_on_a_long_segment(channels):
    """Both scores on 2^17 samples of a stationary multisine, over the bandwidths searched."""
    measured, noise = _multisine(1 << 17, seed=3, channels=channels)
    first = channels[0]
    order = {"displacement": 0, "velocity": 1, "acceleration": 2}[first]
    q_ref = 0.1 ** (6 - 2 * order) * noise[first] ** 2 * FS ** (5 - 2 * order)
    per_decade = 6 - 2 * order
    scores = []
    for decades in (-1.0, -0.5, 0.0, 0.5):  # smoother bandwidth 0.01 to 0.3 rad/sample
        q = q_ref * 10.0 ** (per_decade * (decades + 1.0))
        time_score = _time_domain_score(q, measured, noise)
        frequency_score = _frequency_score(q, measured, noise)
        scores.append((time_score, frequency_score))
        # the tapers weight the ends less and the smoother's ends are filter quality:
        # a few 1e-3 of the score on 2^17 samples
        np.testing.assert_allclose(
            frequency_score,
            time_score,
            rtol=5e-3,
            err_msg=f"GCV score at bandwidth 10^{decades - 1:g} rad/sample, {channels}",
        )
    time_best = int(np.argmin([s[0] for s in scores]))
    frequency_best = int(np.argmin([s[1] for s in scores]))
    assert time_best == frequency_best, f"the two scores order the bandwidths differently: {scores}"


def test_measurement_response_is_the_smoother_run_on_a_tone():
    """T(theta) from the eigenvectors against run_smoother on a noise-free tone in one row."""
    n = 60_000
    t = np.arange(n)
    middle = slice(n // 4, 3 * n // 4)
    q = 1e3
    gains = smoother_gains(FS, NOISE, q, **OPTIONS)
    trial = gcv.trial_design(scaled_model(FS, NOISE, q, **OPTIONS))
    scale = gains._modal["input_scale"]
    for theta in (0.02, 0.3, 1.2):
        response = gcv.measurement_response(trial, np.array([theta]))[0]
        for column, name in enumerate(gains.channels):
            tone = np.exp(1j * theta * t)
            inputs = {k: np.zeros(n) for k in gains.channels}
            inputs[name] = np.real(tone) * scale[column]
            run = run_smoother(gains, **inputs)
            fitted = {
                "displacement": run["displacement"],
                "acceleration": run["acceleration"] + run["bias"],
            }
            for row, out in enumerate(gains.channels):
                values = fitted[out][middle] / scale[row]
                # least squares of the fitted row on cos and sin: the complex gain
                basis = np.column_stack([np.cos(theta * t[middle]), -np.sin(theta * t[middle])])
                (re, im), *_ = np.linalg.lstsq(basis, values, rcond=None)
                np.testing.assert_allclose(
                    [re, im],
                    [response[row, column].real, response[row, column].imag],
                    atol=1e-7,
                    err_msg=f"T[{out}, {name}] at {theta} rad/sample",
                )


def test_segment_spectrum_keeps_the_tapered_energy():
    """Parseval: the band sums of the cross-periodogram's trace = the tapered energy."""
    rng = np.random.default_rng(5)
    for n in (4097, 1 << 15):
        z = rng.standard_normal((2, n)) * np.array([[1.0], [3.0]])
        spectrum = gcv.segment_spectrum(z)
        taper = gcv.raised_cosine_taper(n)
        energy = np.sum((z * taper) ** 2)
        np.testing.assert_allclose(
            np.real(np.einsum("kii->", spectrum.cross)),
            energy,
            rtol=1e-12,
            err_msg=f"Parseval over {n} samples",
        )
        assert np.all(np.diff(spectrum.theta) > 0.0), "band frequencies increase"
        assert spectrum.theta[-1] <= np.pi + 1e-12, "bands end at the Nyquist frequency"


def test_band_edges_cover_every_bin_once():
    for n_bins in (10, 1025, 65537):
        edges = gcv.band_edges(n_bins)
        assert edges[0] == 0 and np.all(np.diff(edges) >= 1) and edges[-1] < n_bins
        widths = np.diff(np.append(edges, n_bins))
        starts = edges.astype(float)
        assert np.all(widths <= np.maximum(1.0, starts / gcv.BAND_BINS) + 1), "band widths"


@pytest.mark.parametrize("q", [1e-3, 1.0, 1e3, 1e6])
def test_eigenvector_dare_equals_the_schur_solution(q):
    """The trial designs' Riccati solution against scipy's solve_discrete_are."""
    model = scaled_model(FS, NOISE, q, **OPTIONS)
    n = model.n_states
    a = np.zeros((n, n))
    a[0, 1] = a[1, 2] = 1.0
    qc = np.diag([0.0, 0.0, model.jerk, 1e-9])
    vanloan = linalg.expm(np.block([[-a, qc], [np.zeros((n, n)), a.T]]))
    transition = vanloan[n:, n:].T
    qd = transition @ vanloan[:n, n:]
    qd = 0.5 * (qd + qd.T)
    hs, rs = model.observation, model.noise_covariance
    schur = linalg.solve_discrete_are(transition.T, hs.T, qd, rs)
    eigen = _eigen_dare(transition.T, hs.T, qd, rs)
    assert eigen is not None, "the eigenvector method gave up on a well-posed design"
    np.testing.assert_allclose(
        eigen, schur, rtol=1e-7, atol=1e-9 * np.max(np.abs(schur)), err_msg="DARE"
    )


def test_spectral_search_finds_the_time_domain_jerk_intensity(monkeypatch):
    """design_smoother on 2^17 samples: the spectral GCV against the time-domain GCV."""
    measured, noise = _multisine(1 << 17, seed=11)
    spectral = design_smoother(FS, **measured, noise_std=noise, **OPTIONS)
    monkeypatch.setattr(gcv, "TIME_DOMAIN_SAMPLES", 1 << 20)
    import forcestate.estimation.smoother_noise as noise_module

    monkeypatch.setattr(noise_module, "TIME_DOMAIN_SAMPLES", 1 << 20)
    timed = design_smoother(FS, **measured, noise_std=noise, **OPTIONS)
    # jerk intensity goes as bandwidth^6 with a displacement channel: 0.02 decades of
    # bandwidth (the search's tolerance) is 0.12 decades of q
    np.testing.assert_allclose(
        np.log10(spectral.jerk_intensity),
        np.log10(timed.jerk_intensity),
        atol=0.12,
        err_msg="log10 jerk intensity [m^2/s^5], spectral vs time-domain GCV",
    )
