"""Noise levels and jerk intensity of the smoother, estimated from the data.

See :mod:`forcestate.estimation.smoother` for the method.
"""

from __future__ import annotations

import numpy as np
from scipy import optimize

from forcestate.errors import InputError
from forcestate.estimation.smoother_apply import (
    _forward,
    _offsets,
    _scaled_inputs,
    _warm_state,
    smooth_chunks,
)
from forcestate.estimation.smoother_design import (
    _ORDER,
    CHANNELS,
    SmootherGains,
    smoother_gains,
)
from forcestate.recording import check_sample_rate, check_signal


def noise_floor(values: np.ndarray) -> float:
    """White-noise standard deviation of a channel from its high-frequency floor.

    The robust (MAD) standard deviation of the fourth difference, divided by sqrt(70)
    (the gain of the fourth difference on white noise).  The signal's own fourth
    difference is (w h)^4 of its amplitude, negligible at 10 or more samples per cycle.
    """
    d4 = np.diff(np.asarray(values, dtype=float), 4)
    mad = float(np.median(np.abs(d4 - np.median(d4))))
    floor = 1e-12 * float(np.sqrt(np.mean(np.square(values)))) or 1e-300
    return max(1.482602218505602 * mad / np.sqrt(70.0), floor)


def lowest_test_frequency(force, sample_rate: float, fraction: float = 0.01) -> float:
    """Frequency [Hz] below which ``fraction`` of the force's (mean-removed) power lies."""
    force = np.asarray(force, dtype=float)
    spectrum = np.abs(np.fft.rfft(force - np.mean(force))) ** 2
    if spectrum.sum() == 0:
        raise InputError("the force channel is constant; it carries no excitation")
    freqs = np.fft.rfftfreq(force.size, 1.0 / sample_rate)
    cumulative = np.cumsum(spectrum) / spectrum.sum()
    return float(max(freqs[np.searchsorted(cumulative, fraction)], freqs[1]))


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


def _gcv(gains: SmootherGains, y: np.ndarray) -> float:
    """Generalised cross-validation score of the smoother on the measured rows."""
    chunk = {name: y[i] * gains._modal["input_scale"][i] for i, name in enumerate(gains.channels)}
    _, states = next(smooth_chunks(gains, [chunk], keep_forward=True))
    modal = gains._modal
    m = modal["n_measured"]
    ss = np.vstack([states[name] for name in (*CHANNELS, "bias")[: gains.n_states]])
    fitted = modal["observation"][:m] @ (ss / modal["scale"][:, None])
    weights = 1.0 / np.sqrt(
        np.diag(
            modal["innovation"] - modal["observation"] @ modal["predicted"] @ modal["observation"].T
        )[:m]
    )
    residual = (y - fitted) * weights[:, None]
    hat = np.sum(
        np.diag(modal["observation"] @ modal["smoothed"] @ modal["observation"].T)[:m] * weights**2
    )
    return float(np.mean(residual**2) / (1.0 - hat / m) ** 2)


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
        :func:`noise_floor`.
    jerk_intensity : float, optional
        White-jerk intensity q [m^2/s^5]; estimated by maximising the innovation
        likelihood (bounded search over log q) when not given.
    bias_frequency, drift_frequency : float, optional
        Bias separation and drift cut-off [Hz] (see the module notes); needed when used.
    likelihood_samples : int
        At most this many samples from the middle of the record enter the likelihood.

    Returns
    -------
    SmootherGains
    """
    fs = check_sample_rate(sample_rate)
    if jerk_method not in ("gcv", "likelihood"):
        raise InputError(f"jerk_method must be 'gcv' or 'likelihood', got {jerk_method!r}")
    given = {"displacement": displacement, "velocity": velocity, "acceleration": acceleration}
    arrays = {name: check_signal(v, name=name) for name, v in given.items() if v is not None}
    if not arrays:
        raise InputError("the smoother needs at least one motion channel")
    noise_std = dict(noise_std or {})
    unused = set(noise_std) - set(arrays)
    if unused:
        raise InputError(
            f"noise level given for {', '.join(sorted(unused))}, which is not measured"
        )
    estimated = [name for name in arrays if name not in noise_std]
    noise = {
        name: noise_std.get(name) or noise_floor(arrays[name])
        for name in CHANNELS
        if name in arrays
    }
    options = {"bias_frequency": bias_frequency, "drift_frequency": drift_frequency}
    if jerk_intensity is None:
        channels = [name for name in CHANNELS if name in arrays]
        n_samples = arrays[channels[0]].size
        start = max(0, (n_samples - likelihood_samples) // 2)
        segment = {name: arrays[name][start : start + likelihood_samples] for name in channels}
        # reference intensity: q at which the first channel alone gives a 0.1 rad/sample band
        first = channels[0]
        h = 1.0 / fs
        order = _ORDER[first]
        q_ref = 0.1 ** (6 - 2 * order) * noise[first] ** 2 * h ** (2 * order - 5)

        def cost(log_q):
            try:
                trial = smoother_gains(
                    fs,
                    noise,
                    q_ref * 10.0**log_q,
                    estimated=(),
                    _filter_only=jerk_method == "likelihood",
                    **options,
                )
            except InputError:
                return np.inf
            y = _scaled_inputs(trial, segment, offsets=_offsets(trial, [segment]))
            return -_log_likelihood(trial, y) if jerk_method == "likelihood" else _gcv(trial, y)

        best = optimize.minimize_scalar(
            cost, bounds=(-14.0, 10.0), method="bounded", options={"xatol": 0.05}
        )
        jerk_intensity = q_ref * 10.0**best.x
        estimated.append("jerk_intensity")
    return smoother_gains(fs, noise, jerk_intensity, estimated=tuple(estimated), **options)
