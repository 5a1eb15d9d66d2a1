"""The jerk search's GCV score from the segment's spectrum (issue 13), against the time domain.

The reference is the score of the segment smoothed whole (``time_domain_gcv``: the
smoother's own warm start, RTS end and chunked application, as the search ran before).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from scipy import linalg

from forcestate.estimation import design_smoother, run_smoother, smooth_chunks, smoother_gains
from forcestate.estimation import smoother_gcv as gcv
from forcestate.estimation.smoother_apply import _offsets, _run_modal, _scaled_inputs
from forcestate.estimation.smoother_design import (
    CHANNELS,
    _decay_samples,
    _eigen_dare,
    _real_modal,
    _transition,
    scaled_model,
)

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


GCV_CHUNK = 1 << 14  # samples per chunk of the reference's smoothing


def _time_domain_gcv(gains, y):
    """The search's former score, as it was: the segment smoothed (in chunks) with the
    smoother's warm start and RTS end, on scaled measurements ``y``, shape (m, N)."""
    if not np.all(np.diag(gains._modal["smoothed"]) > 0.0):
        return np.inf
    modal = gains._modal
    m = modal["n_measured"]
    # 1 / measurement noise std in scaled units (R itself: no cancellation of P - HPH^T)
    weights = modal["input_scale"] / np.asarray(gains.noise_std)
    hat = np.sum(
        np.diag(modal["observation"] @ modal["smoothed"] @ modal["observation"].T)[:m] * weights**2
    )
    if not np.isfinite(hat) or hat >= m:
        return np.inf
    bounds = range(0, y.shape[1], GCV_CHUNK)
    chunks = [
        {
            name: y[i, lo : lo + GCV_CHUNK] * modal["input_scale"][i]
            for i, name in enumerate(gains.channels)
        }
        for lo in bounds
    ]
    total = 0.0
    for index, states in smooth_chunks(gains, chunks, keep_forward=True):
        ss = np.vstack([states[name] for name in (*CHANNELS, "bias")[: gains.n_states]])
        fitted = modal["observation"][:m] @ (ss / modal["scale"][:, None])
        block = y[:, bounds[index] : bounds[index] + GCV_CHUNK]
        total += float(np.sum(((block - fitted) * weights[:, None]) ** 2))
    return total / y.size / (1.0 - hat / m) ** 2


def _time_domain_score(q, measured, noise):
    gains = smoother_gains(FS, noise, q, **OPTIONS)
    y = _scaled_inputs(gains, measured, offsets=_offsets(gains, [measured]))
    return _time_domain_gcv(gains, y)


def _spectrum(measured, noise):
    drift = "displacement" not in measured
    whitened = np.vstack(
        [(measured[k] - (np.mean(measured[k]) if drift else 0.0)) / noise[k] for k in noise]
    )
    return gcv.segment_spectrum(whitened)


def _trial(q, noise):
    return gcv.trial_design(scaled_model(FS, noise, q, **OPTIONS))


def _frequency_score(q, measured, noise):
    return gcv.frequency_gcv(_trial(q, noise), _spectrum(measured, noise))


def _tones(n_samples: int, noise: float, seed: int):
    """A 10 Hz tone and its weak harmonics (a cubic joint's), measured with little noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_samples) / FS
    tones = [(10.0, 1e-3), (30.0, 3e-5), (50.0, 3e-6), (70.0, 5e-7)]
    x = sum(a * np.sin(2 * np.pi * f * t) for f, a in tones)
    acc = sum(-a * (2 * np.pi * f) ** 2 * np.sin(2 * np.pi * f * t) for f, a in tones)
    std = {"displacement": noise * 1e-3, "acceleration": noise * np.std(acc)}
    measured = {
        "displacement": x + std["displacement"] * rng.standard_normal(n_samples),
        "acceleration": acc + std["acceleration"] * rng.standard_normal(n_samples),
    }
    return measured, std


CASES = {
    "multisine x,a": lambda: _multisine(1 << 17, 3),
    "multisine x": lambda: _multisine(1 << 17, 3, ("displacement",)),
    "multisine v,a (drift)": lambda: _multisine(1 << 17, 3, ("velocity", "acceleration")),
    "tones at 0.1 % noise": lambda: _tones(60_000, 1e-3, 8),
    "short multisine x": lambda: _multisine(6000, 4, ("displacement",)),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_spectral_gcv_equals_the_time_domain_gcv(case):
    """Both scores over the bandwidths searched, on long and short, clean and noisy records."""
    measured, noise = CASES[case]()
    first = next(iter(noise))
    order = {"displacement": 0, "velocity": 1, "acceleration": 2}[first]
    q_ref = 0.1 ** (6 - 2 * order) * noise[first] ** 2 * FS ** (5 - 2 * order)
    per_decade = 6 - 2 * order
    compared = 0
    for decades in (-1.5, -1.0, -0.5, 0.0, 0.5):  # smoother bandwidth 0.003-0.3 rad/sample
        q = q_ref * 10.0 ** (per_decade * (decades + 1.0))
        trial = _trial(q, noise)
        if gcv.edge_correction(trial, _spectrum(measured, noise)) is not None:
            compared += 1  # else the design's memory is over a sixth of the segment
        spectral = _frequency_score(q, measured, noise)
        # the periodogram summed over bands: a few 1e-6 of the score
        np.testing.assert_allclose(
            spectral,
            _time_domain_score(q, measured, noise),
            rtol=2e-5,
            err_msg=f"GCV score at bandwidth 10^{decades - 1:g} rad/sample, {case}",
        )
    assert compared >= 3, f"only {compared} bandwidths short enough for the edge runs"
    if case == "short multisine x":  # the whole-run path is compared too
        assert compared < 5, "every design took the edge runs on 6000 samples"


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


def test_segment_spectrum_keeps_the_energy():
    """Parseval: the band sums of the cross-periodogram's trace = the segment's energy."""
    rng = np.random.default_rng(5)
    for n in (4097, 1 << 15):
        z = rng.standard_normal((2, n)) * np.array([[1.0], [3.0]])
        spectrum = gcv.segment_spectrum(z)
        np.testing.assert_allclose(
            np.real(np.einsum("kii->", spectrum.cross)),
            np.sum(z**2),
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


@pytest.mark.parametrize("case", ["multisine x,a", "tones at 0.1 % noise", "short multisine x"])
def test_the_search_finds_the_jerk_intensity_of_the_time_domain_search(case, monkeypatch):
    """design_smoother with the spectral score against the same search smoothing each trial."""
    import forcestate.estimation.smoother_noise as noise_module

    measured, noise = CASES[case]()
    spectral = design_smoother(FS, **measured, noise_std=noise, **OPTIONS)

    def designed(model, start=None):  # the former trial: smoother_gains, then smoothing
        q = model.jerk * model.length_scale**2 * FS**5
        gains = smoother_gains(
            FS, dict(zip(model.channels, model.sigma, strict=True)), q, _bias_start=start, **OPTIONS
        )
        return SimpleNamespace(gains=gains, model=model, q_bias=gains._modal["q_bias"])

    def scored(trial, spectrum):
        scale = np.sqrt(np.diag(trial.model.noise_covariance)[: len(trial.model.channels)])
        return _time_domain_gcv(trial.gains, spectrum.segment * scale[:, None])

    monkeypatch.setattr(noise_module, "trial_design", designed)
    monkeypatch.setattr(noise_module, "frequency_gcv", scored)
    timed = design_smoother(FS, **measured, noise_std=noise, **OPTIONS)
    # the scores agree to a few 1e-6, the search's tolerance is 0.02 decades of bandwidth
    # (0.12 decades of q): the same trials win
    np.testing.assert_allclose(
        spectral.jerk_intensity,
        timed.jerk_intensity,
        rtol=1e-9,
        err_msg=f"jerk intensity [m^2/s^5], spectral vs time-domain GCV, {case}",
    )


def _edge_correction_runs(trial, spectrum):
    """The edge correction as it was before its closed form (the reference): every end run
    sample by sample (the warm start's reverse filter, the head's filter and RTS pass, the
    tail's RTS pass from the RTS end, the periodic runs over the whole 6 Z wrap)."""
    model = trial.model
    m, n = len(model.channels), model.n_states
    forward, backward = _real_modal(trial.forward), _real_modal(trial.smoother)
    span = max(
        _decay_samples(forward[2], gcv.EDGE_DECAY), _decay_samples(backward[2], gcv.EDGE_DECAY)
    )
    total = spectrum.segment.shape[1]
    if gcv.EDGE_RUNS * span > total:
        return None
    noise = np.sqrt(np.diag(model.noise_covariance)[:m])
    z = p = span
    first = spectrum.segment[:, : z + 2 * p] * noise[:, None]
    last = spectrum.segment[:, total - z - 2 * p :] * noise[:, None]
    (basis_f, inverse_f, blocks_f), (basis_s, inverse_s, blocks_s) = forward, backward
    transition = _transition(n)
    into = inverse_f @ trial.kalman[:, :m]
    between = inverse_s @ (np.eye(n) - trial.smoother @ transition) @ basis_f
    out = model.observation[:m] @ basis_s
    weights = 1.0 / noise[:, None]

    def filtered_run(data, start):
        return _run_modal(blocks_f, into @ data, start)

    def smoothed_run(modal_filtered, after):
        inputs = between @ np.ascontiguousarray(modal_filtered[:, ::-1])
        return _run_modal(blocks_s, inputs, after)[:, ::-1]

    def squares(modal_smoothed, data):
        return float(np.sum(((data - out @ modal_smoothed) * weights) ** 2))

    wrapped = np.hstack([last, first])
    filtered = filtered_run(wrapped, np.zeros(n))
    smoothed = smoothed_run(filtered, np.zeros(n))
    periodic = squares(smoothed[:, 2 * p : 2 * p + 2 * z], wrapped[:, 2 * p : 2 * p + 2 * z])
    warm = min(_decay_samples(forward[2], 1e-8), 1 << 20, total)
    head = first[:, : z + p]
    head_start = inverse_f @ gcv._warm_start(trial, forward, first, warm)
    head_smoothed = smoothed_run(filtered_run(head, head_start), smoothed[:, 2 * z + 3 * p])
    start = squares(head_smoothed[:, :z], head[:, :z])
    tail = last[:, p:]
    tail_filtered = filtered[:, p : z + 2 * p]
    after = inverse_s @ (transition @ (basis_f @ tail_filtered[:, -1]))
    tail_smoothed = smoothed_run(tail_filtered, after)
    end = squares(tail_smoothed[:, p:], tail[:, p:])
    return start + end - periodic, start + end + periodic


def _random_stable_design(rng, channels):
    """A trial design of random noise levels, jerk intensity and slow rates (stable)."""
    noise = {name: float(10.0 ** rng.uniform(-1, 1)) * NOISE_SCALE[name] for name in channels}
    q = float(10.0 ** rng.uniform(-1, 7))
    options = {
        "bias_frequency": float(10.0 ** rng.uniform(-0.5, 0.5)),
        "drift_frequency": float(10.0 ** rng.uniform(-0.3, 0.5)),
    }
    return gcv.trial_design(scaled_model(FS, noise, q, **options)), noise


NOISE_SCALE = {"displacement": 2e-6, "velocity": 2e-4, "acceleration": 1e-2}
CHANNEL_SETS = [("displacement", "acceleration"), ("displacement",), ("velocity", "acceleration")]


@pytest.mark.parametrize("clean", [False, True], ids=["noisy", "noise-free"])
def test_closed_form_edge_correction_equals_the_end_runs(clean):
    """The closed-form ends against the runs sample by sample, on random stable designs."""
    rng = np.random.default_rng(21)
    compared = 0
    for trial_index in range(12):
        channels = CHANNEL_SETS[trial_index % len(CHANNEL_SETS)]
        trial, noise = _random_stable_design(rng, channels)
        measured, _ = _multisine(1 << 16, 30 + trial_index, channels)
        if clean:  # the multisine without its noise: the residuals are the smoother's bias
            truth_rng = np.random.default_rng(30 + trial_index)
            measured = _noise_free_multisine(1 << 16, truth_rng, channels)
        spectrum = _spectrum(measured, noise)
        reference = _edge_correction_runs(trial, spectrum)
        closed = gcv.edge_correction(trial, spectrum)
        if reference is None:
            assert closed is None, "the closed form ran a design too long for the segment"
            continue
        compared += 1
        difference, magnitude = reference
        # the correction is a difference of sums over 2 Z samples: its rounding is that of
        # the sums (magnitude), the runs' own rounding a few 1e-15 of the states
        np.testing.assert_allclose(
            closed,
            difference,
            rtol=1e-10,
            atol=1e-10 * magnitude,
            err_msg=f"edge correction (whitened squares), design {trial_index} {channels}",
        )
    assert compared >= 8, f"only {compared} designs short enough for the edge runs"


def _noise_free_multisine(n_samples, rng, channels):
    """The motion of :func:`_multisine` without measurement noise (its own random tones)."""
    t = np.arange(n_samples) / FS
    freqs = rng.uniform(1.0, 40.0, 25)
    phases = rng.uniform(0.0, 2 * np.pi, freqs.size)
    amps = 1e-4 / np.sqrt(freqs)
    w = 2 * np.pi * freqs
    arg = w[:, None] * t[None, :] + phases[:, None]
    truth = {
        "displacement": amps @ np.sin(arg),
        "velocity": (amps * w) @ np.cos(arg),
        "acceleration": -(amps * w * w) @ np.sin(arg) + 3e-3,
    }
    return {name: truth[name] for name in channels}


def test_closed_form_warm_start_equals_the_reverse_run():
    """The warm start's reverse filter end state in closed form against the run."""
    rng = np.random.default_rng(4)
    for trial_index in range(6):
        channels = CHANNEL_SETS[trial_index % len(CHANNEL_SETS)]
        trial, noise = _random_stable_design(rng, channels)
        measured, _ = _multisine(20_000, 50 + trial_index, channels)
        scale = np.sqrt(np.diag(trial.model.noise_covariance)[: len(channels)])
        y = _spectrum(measured, noise).segment * scale[:, None]
        forward = _real_modal(trial.forward)
        length = min(_decay_samples(forward[2], 1e-8), y.shape[1])
        reference = gcv._warm_start(trial, forward, y, length)
        closed = gcv._filter_end(trial, gcv._eigen(trial), y, length)
        np.testing.assert_allclose(
            closed,
            reference,
            rtol=1e-10,
            atol=1e-10 * np.max(np.abs(reference)),
            err_msg=f"warm-start state (scaled units), design {trial_index} {channels}",
        )


def _double_sum_response(trial, phasor, row_scale, column_scale):
    """T as the double sum over eigenvalue pairs (the former evaluation, the reference):
    sum_ij C_ij / ((1 - mu_i z)(1 - lambda_j / z))."""
    model = trial.model
    m, n = len(model.channels), model.n_states
    values_f, vectors_f = np.linalg.eig(trial.forward)
    values_s, vectors_s = np.linalg.eig(trial.smoother)
    into_f = np.linalg.solve(vectors_f, trial.kalman[:, :m]) * column_scale[None, :]
    between = np.linalg.solve(vectors_s, (np.eye(n) - trial.smoother @ _transition(n)) @ vectors_f)
    out_s = (model.observation[:m] @ vectors_s) * row_scale[:, None]
    coefficients = np.einsum("ai,ij,jb->ijab", out_s, between, into_f)
    outer = 1.0 / (1.0 - np.multiply.outer(phasor, values_s))
    inner = 1.0 / (1.0 - np.multiply.outer(phasor.conj(), values_f))
    return np.einsum("ki,kj,ijab->kab", outer, inner, coefficients)


def test_partial_fraction_response_equals_the_double_sum():
    """T in partial fractions against the double sum, and the periodic residual with it."""
    rng = np.random.default_rng(9)
    for trial_index in range(9):
        channels = CHANNEL_SETS[trial_index % len(CHANNEL_SETS)]
        trial, noise = _random_stable_design(rng, channels)
        measured, _ = _multisine(1 << 15, 60 + trial_index, channels)
        spectrum = _spectrum(measured, noise)
        m = len(channels)
        scale = np.sqrt(np.diag(trial.model.noise_covariance)[:m])
        reference = _double_sum_response(trial, spectrum.phasor, 1.0 / scale, scale)
        closed = gcv._response(gcv._response_terms(trial, 1.0 / scale, scale), spectrum.phasor, m)
        np.testing.assert_allclose(
            closed,
            reference,
            rtol=0.0,
            atol=1e-12 * max(1.0, np.max(np.abs(reference))),
            err_msg=f"T (whitened, dimensionless), design {trial_index} {channels}",
        )
        error = np.eye(m) - reference
        periodic = np.real(np.einsum("kab,kbc,kac->", error, spectrum.cross, error.conj()))
        np.testing.assert_allclose(
            gcv._periodic_residual(trial, spectrum, scale),
            periodic,
            rtol=1e-10,
            err_msg=f"periodic residual (whitened squares), design {trial_index} {channels}",
        )
