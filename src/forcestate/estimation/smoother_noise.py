"""Noise levels and jerk intensity of the smoother, estimated from the data.

See :mod:`forcestate.estimation.smoother` for the method.
"""

from __future__ import annotations

import warnings

import numpy as np

from forcestate.errors import InputError
from forcestate.estimation.smoother_apply import (
    _forward,
    _offsets,
    _scaled_inputs,
    _warm_state,
)
from forcestate.estimation.smoother_design import (
    _ORDER,
    CHANNELS,
    SmootherGains,
    scaled_model,
    smoother_gains,
)
from forcestate.estimation.smoother_gcv import (
    frequency_gcv,
    segment_spectrum,
    trial_design,
)
from forcestate.recording import check_sample_rate, check_signal
from forcestate.signals import median, power_frequency, welch_density
from forcestate.threads import on_one_blas_thread

FLOOR_SAMPLES = 1 << 18  # noise_floor reads at most this many samples (MAD spread ~0.4 %)
FLOOR_BLOCKS = 16  # ... in this many evenly spaced blocks


def bounded_blocks(values: np.ndarray, total: int = FLOOR_SAMPLES, blocks: int = FLOOR_BLOCKS):
    """The record itself when it has at most ``total`` samples, else ``blocks`` evenly
    spaced contiguous blocks of ``total // blocks`` samples, shape (blocks, total // blocks).

    What the noise estimates read: a bounded cost whatever the record's length.
    """
    values = np.asarray(values, dtype=float)
    if values.size <= total:
        return values[None, :]
    length = total // blocks
    starts = np.linspace(0, values.size - length, blocks).astype(np.int64)
    return np.stack([values[s : s + length] for s in starts])


def noise_floor(values: np.ndarray) -> float:
    """White-noise standard deviation of a channel from its high-frequency floor.

    The robust (MAD) standard deviation of the fourth difference, divided by sqrt(70)
    (the gain of the fourth difference on white noise).  The signal's own fourth
    difference is (w h)^4 of its amplitude, negligible at 10 or more samples per cycle.
    Records longer than 2^18 samples are read in 16 evenly spaced blocks of 2^14
    samples (:func:`bounded_blocks`; the fourth difference within each block).
    """
    blocks = bounded_blocks(values)
    d4 = np.diff(blocks, 4, axis=1).ravel()
    centre = median(d4)
    np.abs(np.subtract(d4, centre, out=d4), out=d4)  # the deviations, in place
    mad = median(d4, overwrite=True)
    return _floored(1.482602218505602 * mad / np.sqrt(70.0), blocks)


def _floored(estimate: float, blocks: np.ndarray) -> float:
    """max(estimate, 1e-12 x the RMS of ``blocks``, 1e-300): the floor of a noise level.

    The RMS (a squared copy of the blocks) is formed only when the floor could bind: it
    never exceeds the peak magnitude, two passes without a copy.
    """
    peak = max(float(np.max(blocks)), -float(np.min(blocks)))
    if estimate > 1e-300 and estimate > 1.000001e-12 * peak:
        return estimate
    return max(estimate, 1e-12 * float(np.sqrt(np.mean(np.square(blocks)))) or 1e-300)


def spectral_noise_floor(
    values: np.ndarray, sample_rate: float, band_frequency: float | None = None
) -> float | None:
    """White-noise standard deviation from the spectrum above the signal's band.

    The median of the Welch power spectral density (Hann segments of at most 1024 samples,
    at least 16 of them, at most 256 of them averaged: :func:`forcestate.signals.welch_density`)
    over the frequencies above ``band_frequency``, times fs / 2.  The
    median ignores spectral lines; a spectrum that falls off above the band (an
    anti-alias filter) gives the level of its upper half.

    Parameters
    ----------
    values : ndarray, shape (n_samples,)
        One measured channel (SI).
    sample_rate : float
        Sample rate fs [Hz].
    band_frequency : float, optional
        Upper end of the signal's band [Hz]; default: 3/8 of fs.

    Returns
    -------
    float or None
        The standard deviation (SI), or None when fewer than 8 frequencies lie above the
        band (the signal reaches the Nyquist frequency).
    """
    values = np.asarray(values, dtype=float)
    segment = int(max(64, min(1024, values.size // 16)))
    if values.size < 2 * segment:
        return None
    freqs, density = welch_density(values, sample_rate, segment)
    band = 0.375 * sample_rate if band_frequency is None else float(band_frequency)
    above = density[(freqs > band) & (freqs < 0.5 * sample_rate)]
    if above.size < 8:
        return None
    return float(np.sqrt(median(above) * 0.5 * sample_rate))


NO_BAND_METHOD = "fourth difference (no band above the force)"


def noise_level(
    values: np.ndarray, sample_rate: float, band_frequency: float | None = None
) -> tuple[float, str]:
    """Noise standard deviation of one channel and how it was found.

    The smaller of :func:`spectral_noise_floor` (above the signal's band) and
    :func:`noise_floor` (fourth difference).  Both over-estimate when signal leaks into
    them, never under-estimate white noise, so the smaller is the sanity bound of the
    other.  The 4th-difference floor alone is used when no frequencies lie above the band.

    Returns
    -------
    std : float
        Noise standard deviation (SI).
    method : str
        ``"spectrum"``, ``"fourth difference"`` (the smaller of the two), or
        ``NO_BAND_METHOD`` when no frequencies lie above the force's band.
    """
    difference = noise_floor(values)
    spectral = spectral_noise_floor(values, sample_rate, band_frequency)
    if spectral is None:
        return difference, NO_BAND_METHOD
    if spectral >= difference:
        return difference, "fourth difference"
    return _floored(spectral, bounded_blocks(values)), "spectrum"


def lowest_test_frequency(force, sample_rate: float, fraction: float = 0.01) -> float:
    """Frequency [Hz] below which ``fraction`` of the force's (mean-removed) power lies."""
    return power_frequency(force, sample_rate, fraction)


def _log_likelihood(gains: SmootherGains, y: np.ndarray) -> float:
    """Innovation log-likelihood of the steady-state filter (scaled units, constant dropped)."""
    modal = gains._modal
    w = _forward(gains, y, _warm_state(gains, y))
    s = modal["v"] @ w
    m = modal["n_measured"]  # the drift pseudo-measurement is left out
    hs, ss = modal["observation"][:m], modal["innovation"][:m, :m]
    e = y[:, 1:] - hs @ modal["transition"] @ s[:, :-1]
    skip = min(gains.settle_samples, e.shape[1] // 4)
    e = e[:, skip:]
    _, logdet = np.linalg.slogdet(ss)
    return float(-0.5 * (np.sum(e * np.linalg.solve(ss, e)) + e.shape[1] * logdet))


GRID_DECADES = 0.5  # coarse grid of the jerk search, in decades of the smoother bandwidth
REFINE_DECADES = 0.25 / 12.0  # ... and the tolerance of its refinement in the best cell
GOLDEN = 0.5 * (3.0 - np.sqrt(5.0))  # the golden section's smaller fraction


def _refine_in_cell(
    cost, centre: float, step: float, top: float, best: float, tolerance: float
) -> float:
    """The minimiser of ``cost`` in [centre - step, min(centre + step, top)] to ``tolerance``.

    Golden-section search (the cell of the coarse grid's best point ``centre``, whose score
    is ``best``; kept when nothing found beats it), to the tolerance that
    ``scipy.optimize.minimize_scalar(method="bounded")`` had here (0.02 decades of the
    bandwidth) with about as many evaluations, without importing scipy.optimize, which
    costs the command 0.3-0.5 s of CPU and 20 MB at start-up.
    """
    low, high = centre - step, min(centre + step, top)
    inner = (low + GOLDEN * (high - low), high - GOLDEN * (high - low))
    scores = [cost(inner[0]), cost(inner[1])]
    while high - low > tolerance:
        if scores[0] <= scores[1]:  # the minimum is left of inner[1]
            high = inner[1]
            inner = (low + GOLDEN * (high - low), inner[0])
            scores = [cost(inner[0]), scores[0]]
        else:
            low = inner[0]
            inner = (inner[1], high - GOLDEN * (high - low))
            scores = [scores[1], cost(inner[1])]
    i = int(np.argmin(scores))
    return float(inner[i]) if scores[i] < best else centre


@on_one_blas_thread
def design_smoother(
    sample_rate: float,
    *,
    displacement=None,
    velocity=None,
    acceleration=None,
    noise_std: dict | None = None,
    jerk_intensity: float | None = None,
    bias_frequency: float | None = None,
    drift_frequency: float | None = None,
    jerk_method: str = "gcv",
    likelihood_samples: int = 1 << 17,
    band_frequency: float | None = None,
) -> SmootherGains:
    """Design the smoother for the channels given, estimating what is not given.

    Parameters
    ----------
    sample_rate : float
        Sample rate fs [Hz].
    displacement, velocity, acceleration : ndarray, shape (n_samples,), optional
        Measured channels [m], [m/s], [m/s^2]; those given are used (at least one).
    noise_std : dict of str to float, optional
        Known noise standard deviations by channel; the others are estimated with
        :func:`noise_level` (spectrum above ``band_frequency``, bounded by the
        fourth-difference floor).
    jerk_intensity : float, optional
        White-jerk intensity q [m^2/s^5]; estimated by maximising the innovation
        likelihood (a grid then a finer search over log q) when not given.
    bias_frequency, drift_frequency : float, optional
        Bias separation and drift cut-off [Hz] (see the module notes); needed when used.
    jerk_method : str
        ``"gcv"`` (generalised cross-validation, default) or ``"likelihood"``.  The GCV
        score is computed from one transform of the segment and time-domain runs over its
        ends (:mod:`forcestate.estimation.smoother_gcv`; equal to smoothing the segment
        whole, to a few 1e-6).
    likelihood_samples : int
        At most this many samples from the middle of the record enter the search (2^17;
        2^15 was tried and moved k3 of a 2.4e5-sample joint by 0.5 standard errors).
    band_frequency : float, optional
        Upper end of the band carrying the excitation [Hz]; the noise floors are read
        above it (default 3/8 of fs).

    Returns
    -------
    SmootherGains
    """
    fs = check_sample_rate(sample_rate)
    if jerk_method not in ("gcv", "likelihood"):
        raise InputError(f"jerk_method must be 'gcv' or 'likelihood', got {jerk_method!r}")
    arrays = _measured_channels(displacement, velocity, acceleration)
    noise, methods, estimated = _noise_levels(arrays, noise_std, fs, band_frequency)
    options = {"bias_frequency": bias_frequency, "drift_frequency": drift_frequency}
    if jerk_intensity is None:
        jerk_intensity = _searched_jerk_intensity(
            fs, arrays, noise, options, jerk_method, likelihood_samples
        )
        estimated.append("jerk_intensity")
    return smoother_gains(
        fs,
        noise,
        jerk_intensity,
        estimated=tuple(estimated),
        noise_methods=tuple(methods.items()),
        **options,
    )


def _measured_channels(displacement, velocity, acceleration) -> dict:
    """The motion channels given, checked, by name in the order displacement, velocity,
    acceleration; one line when none is given."""
    given = {"displacement": displacement, "velocity": velocity, "acceleration": acceleration}
    arrays = {name: check_signal(v, name=name) for name, v in given.items() if v is not None}
    if not arrays:
        raise InputError("the smoother needs at least one motion channel")
    return arrays


def _noise_levels(arrays: dict, noise_std: dict | None, fs: float, band_frequency) -> tuple:
    """(noise, methods, estimated): the noise standard deviation of every measured channel
    (SI, in the order of ``CHANNELS``), given or from :func:`noise_level`; how each
    estimated one was found; and the names of the estimated channels (a list, the jerk
    intensity appended when it is searched).  One line for a level given for a channel
    not measured."""
    noise_std = dict(noise_std or {})
    unused = set(noise_std) - set(arrays)
    if unused:
        raise InputError(
            f"noise level given for {', '.join(sorted(unused))}, which is not measured"
        )
    estimated = [name for name in arrays if name not in noise_std]
    noise, methods = {}, {}
    for name in CHANNELS:
        if name in noise_std:
            noise[name] = noise_std[name]
        elif name in arrays:
            noise[name], methods[name] = noise_level(arrays[name], fs, band_frequency)
    return noise, methods, estimated


def _searched_jerk_intensity(
    fs: float, arrays: dict, noise: dict, options: dict, jerk_method: str, likelihood_samples: int
) -> float:
    """The white-jerk intensity q [m^2/s^5] of the best score on the record's middle
    segment (at most ``likelihood_samples`` samples): a coarse grid over log q, then a
    finer search in the best cell (:func:`_best_log_intensity`)."""
    channels = [name for name in CHANNELS if name in arrays]
    n_samples = arrays[channels[0]].size
    start = max(0, (n_samples - likelihood_samples) // 2)
    segment = {name: arrays[name][start : start + likelihood_samples] for name in channels}
    # reference intensity: q at which the first channel alone gives a 0.1 rad/sample band
    first = channels[0]
    h = 1.0 / fs
    order = _ORDER[first]
    q_ref = 0.1 ** (6 - 2 * order) * noise[first] ** 2 * h ** (2 * order - 5)

    # the options' own errors (a bias state without bias_frequency, a drift without
    # drift_frequency) once, here: inside the search a refused trial only scores inf
    scaled_model(fs, noise, q_ref, **options)
    spectrum = None
    if jerk_method == "gcv":  # the segment's spectrum, once for all the trials
        spectrum = _whitened_spectrum(segment, channels, noise)
    per_decade = 6.0 - 2.0 * order
    step = GRID_DECADES * per_decade
    cost = _trial_cost(fs, noise, options, q_ref, step, jerk_method, segment, spectrum)
    log_q = _best_log_intensity(cost, per_decade, step)
    return q_ref * 10.0**log_q


def _whitened_spectrum(segment: dict, channels: list, noise: dict):
    """:func:`segment_spectrum` of the segment's channels divided by their noise levels
    (each mean-removed first when there is no displacement: the drift model's input)."""
    drift = "displacement" not in segment
    centred = [segment[name] - (np.mean(segment[name]) if drift else 0.0) for name in channels]
    return segment_spectrum(
        np.vstack([values / noise[name] for values, name in zip(centred, channels, strict=True)])
    )


def _trial_cost(fs, noise, options, q_ref, step, jerk_method, segment, spectrum):
    """The search's cost of a trial log10(q / q_ref): the GCV score on the whitened
    ``spectrum`` or minus the innovation log-likelihood on ``segment``; inf for a trial
    refused (an InputError or a LinAlgError), the ill-conditioning warnings of extreme
    trial bands silenced.  Each trial's pole placement starts from the nearest finite
    trial closer than ``step`` (the intensities placed are kept by the cost itself)."""
    placed = {}  # log q -> bias intensity of the trials with a finite score

    def cost(log_q):
        try:
            with warnings.catch_warnings():  # extreme trial bands are ill-conditioned
                # scipy.linalg.LinAlgWarning (a RuntimeWarning) of the Riccati fallback,
                # by its message: scipy.linalg is not imported to name its class
                warnings.filterwarnings(
                    "ignore", message="Ill-conditioned matrix", category=RuntimeWarning
                )
                return _score(log_q)
        except (InputError, np.linalg.LinAlgError):
            return np.inf

    def _score(log_q):
        # the refinement's pole placement starts from the nearest finite trial closer
        # than a grid step (the grid itself starts cold: its extreme trials are not usable)
        near = [key for key in placed if abs(key - log_q) < 0.99 * step]
        start = placed[min(near, key=lambda key: abs(key - log_q))] if near else None
        q = q_ref * 10.0**log_q
        if jerk_method == "gcv":
            trial = trial_design(scaled_model(fs, noise, q, **options), start)
            score, q_bias = frequency_gcv(trial, spectrum), trial.q_bias
        else:
            trial = smoother_gains(
                fs, noise, q, estimated=(), _filter_only=True, _bias_start=start, **options
            )
            y = _scaled_inputs(trial, segment, offsets=_offsets(trial, [segment]))
            score, q_bias = -_log_likelihood(trial, y), trial._modal["q_bias"]
        if np.isfinite(score):
            placed[log_q] = q_bias
        return score

    return cost


def _best_log_intensity(cost, per_decade: float, step: float) -> float:
    """The log10(q / q_ref) of the least ``cost``: a coarse grid, then the best cell refined.

    log q from the smoother bandwidth b [rad/sample] of the first channel alone,
    b = 0.1 * 10^(log q / (6 - 2 order)) (``per_decade`` = 6 - 2 order); the score can
    have several local minima and degenerates as b passes the Nyquist frequency: a coarse
    grid over 3e-4 <= b <= pi (``step`` apart), then a finer search in the best cell
    (:func:`_refine_in_cell`).  One line when no trial of the grid is usable.
    """
    grid = per_decade * (np.arange(-3.5, np.log10(np.pi) + 1e-9, GRID_DECADES) + 1.0)
    top = per_decade * (np.log10(np.pi) + 1.0)
    scores = np.array([cost(value) for value in grid])
    if not np.any(np.isfinite(scores)):
        raise InputError("no jerk intensity gives a usable smoother; give jerk_intensity")
    index = int(np.argmin(np.where(np.isfinite(scores), scores, np.inf)))
    tolerance = per_decade * REFINE_DECADES
    return _refine_in_cell(cost, grid[index], step, top, scores[index], tolerance)
