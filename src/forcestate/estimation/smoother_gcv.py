"""Generalised cross-validation of a trial smoother design, in the frequency domain.

The jerk search (:func:`forcestate.estimation.smoother_noise.design_smoother`) scores each
trial intensity q by the GCV score of the smoother on a segment of the record,

    GCV(q) = mean over samples and channels of (r_k / sigma)^2 / (1 - trace(hat) / m)^2,

r_k the measured minus the fitted measurement (H times the smoothed state) and
trace(hat) = trace(H P_s H^T R^-1) the steady-state influence of a sample on its own fit.
The steady-state smoother is linear and time-invariant: the whitened residual of the
measurement rows is (I - T(theta)) applied to the whitened measurements, T the m x m
transfer matrix from the measured rows to their fitted values (forward filter, then
RTS pass), so the residual sum is a quadratic form in the segment's spectrum:

    sum_k |r_k|^2 = sum over rfft bins of trace((I - T) S (I - T)^H),

S the cross-spectral (periodogram) matrix of the whitened segment (Parseval).  The
segment is transformed once (:func:`segment_spectrum`); each trial then costs a 4 x 4
design and T at about two thousand frequencies, not a smoothing of the segment.

A segment of at most ``TIME_DOMAIN_SAMPLES`` is scored in the time domain instead
(:func:`time_domain_gcv`: the segment smoothed, with the smoother's own start and end),
where a trial costs less than 5 ms anyway and the approximations below are least good
(the tapers and the smoother's filter-quality ends are a larger part of a short segment).

Two approximations, both checked against the time-domain score in the tests:

- The segment is tapered at each end (a raised cosine over ``TAPER_FRACTION`` of it) so
  that the periodic wrap of the transform does not put a step into the residual; the
  score is the taper-weighted mean of r_k^2 (weights are ~1 except in the tapers).
- The periodogram is summed over bands: single bins up to ``BAND_BINS`` and bands of
  1/``BAND_BINS`` relative width above, T evaluated at each band's power-weighted mean
  frequency (the first-order error in T's slope cancels; the second is ~1e-5).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import linalg

from forcestate.estimation.smoother_apply import smooth_chunks
from forcestate.estimation.smoother_design import (
    CHANNELS,
    ScaledModel,
    SmootherGains,
    _transition,
    placed_kalman,
)

TIME_DOMAIN_SAMPLES = 1 << 14  # segments up to this long are scored in the time domain
TAPER_FRACTION = 1.0 / 64.0  # raised-cosine taper at each end of the segment
BAND_BINS = 1024  # single rfft bins up to this index, then bands of 1/BAND_BINS relative width


@dataclass(frozen=True)
class SegmentSpectrum:
    """Band-summed cross-periodogram of a whitened, tapered segment.

    Attributes
    ----------
    theta : ndarray, shape (n_bands,)
        Power-weighted mean frequency of each band [rad/sample].
    cross : ndarray, shape (n_bands, m, m), complex
        Sum over the band's rfft bins of c_k Z_k Z_k^H / N (c_k = 2 for the bins standing
        for a negative-frequency twin), Z the rfft of the whitened tapered channels.
    weight : float
        Sum over samples and channels of the squared taper (the residual's normaliser).
    """

    theta: np.ndarray
    cross: np.ndarray
    weight: float


def raised_cosine_taper(n_samples: int, fraction: float = TAPER_FRACTION) -> np.ndarray:
    """Weights, shape (n_samples,): 1 in the middle, a raised cosine over the end fractions."""
    length = int(n_samples * fraction)
    taper = np.ones(n_samples)
    if length > 0:
        ramp = 0.5 * (1.0 - np.cos(np.pi * (np.arange(length) + 0.5) / length))
        taper[:length] = ramp
        taper[n_samples - length :] = ramp[::-1]
    return taper


def band_edges(n_bins: int, band_bins: int = BAND_BINS) -> np.ndarray:
    """Start indices of the bands over ``n_bins`` rfft bins (single bins, then ~k/band_bins)."""
    edges = list(range(min(n_bins, band_bins)))
    k = len(edges)
    while k < n_bins:
        edges.append(k)
        k += max(1, k // band_bins)
    return np.array(edges, dtype=np.int64)


def segment_spectrum(whitened: np.ndarray, fraction: float = TAPER_FRACTION) -> SegmentSpectrum:
    """The band-summed cross-periodogram of ``whitened``, shape (m, n_samples).

    ``whitened`` holds each measured channel over its noise standard deviation (with its
    mean removed where the smoother removes it).
    """
    m, n = whitened.shape
    taper = raised_cosine_taper(n, fraction)
    spectrum = np.fft.rfft(whitened * taper, axis=1)  # (m, n_bins)
    n_bins = spectrum.shape[1]
    twin = np.full(n_bins, 2.0)  # bins standing for themselves and their negative twin
    twin[0] = 1.0
    if n % 2 == 0:
        twin[-1] = 1.0
    per_bin = (twin / n)[:, None, None] * spectrum.T[:, :, None] * spectrum.T.conj()[:, None, :]
    edges = band_edges(n_bins)
    cross = np.add.reduceat(per_bin, edges, axis=0)
    power = np.real(np.einsum("kii->k", per_bin))
    theta = 2.0 * np.pi * np.arange(n_bins) / n
    band_power = np.add.reduceat(power, edges)
    band_moment = np.add.reduceat(power * theta, edges)
    counts = np.diff(np.append(edges, n_bins))
    mean_theta = np.add.reduceat(theta, edges) / counts
    safe = np.where(band_power > 0.0, band_power, 1.0)
    centroid = np.where(band_power > 0.0, band_moment / safe, mean_theta)
    return SegmentSpectrum(theta=centroid, cross=cross, weight=float(m * np.sum(taper**2)))


@dataclass(frozen=True)
class TrialDesign:
    """What the GCV score needs of a trial design (scaled units: time in samples).

    Attributes
    ----------
    model : ScaledModel
        The model designed for.
    kalman : ndarray, shape (n_states, n_rows)
        Steady-state Kalman gain K.
    forward : ndarray, shape (n_states, n_states)
        Filter matrix (I - K H) F.
    smoother : ndarray, shape (n_states, n_states)
        RTS gain G.
    smoothed : ndarray, shape (n_states, n_states)
        Steady-state smoothed covariance P_s.
    q_bias : float
        Bias intensity of the pole placement (scaled), a warm start for nearby trials.
    """

    model: ScaledModel
    kalman: np.ndarray
    forward: np.ndarray
    smoother: np.ndarray
    smoothed: np.ndarray
    q_bias: float


def trial_design(model: ScaledModel, bias_start: float | None = None) -> TrialDesign:
    """Kalman gain, RTS gain and smoothed covariance of ``model`` (as in ``smoother_gains``).

    The Riccati equation by the eigenvector method (``placed_kalman(fast=True)``); none of
    the modal forms the application needs.
    """
    pred, ks, forward, _, q_bias = placed_kalman(model, bias_start, fast=True)
    n, hs = model.n_states, model.observation
    transition = _transition(n)
    filt = (np.eye(n) - ks @ hs) @ pred
    gain = filt @ transition.T @ np.linalg.inv(pred)
    smoothed = linalg.solve_discrete_lyapunov(gain, filt - gain @ pred @ gain.T)
    smoothed = 0.5 * (smoothed + smoothed.T)
    return TrialDesign(model, ks, forward, gain, smoothed, float(q_bias))


def measurement_response(trial: TrialDesign, theta: np.ndarray) -> np.ndarray:
    """T(theta): measured rows to fitted measurements, shape (n_freq, m, m), scaled units.

    The forward filter (I - A e^{-j theta})^-1 K, then the RTS pass
    (I - G e^{j theta})^-1 (I - G F), then H, each through the eigenvectors of A and G:
    T = sum over eigenvalue pairs (i, j) of C_ij / ((1 - mu_i z)(1 - lambda_j / z)), with
    C_ij = (H U)[:, i] (U^-1 (I - G F) V)[i, j] (V^-1 K)[j, :], one matrix product over
    all frequencies.
    """
    model = trial.model
    m, n = len(model.channels), model.n_states
    rows = model.observation[:m]
    values_f, vectors_f = np.linalg.eig(trial.forward)
    values_s, vectors_s = np.linalg.eig(trial.smoother)
    into_f = np.linalg.solve(vectors_f, trial.kalman[:, :m])  # (n, m)
    between = np.linalg.solve(vectors_s, (np.eye(n) - trial.smoother @ _transition(n)) @ vectors_f)
    out_s = rows @ vectors_s  # (m, n)
    coefficients = np.einsum("ai,ij,jb->ijab", out_s, between, into_f).reshape(n * n, m * m)
    z = np.exp(1j * np.asarray(theta, float))[:, None]
    poles = (1.0 / (1.0 - values_s[None, :] * z))[:, :, None] * (
        1.0 / (1.0 - values_f[None, :] / z)
    )[:, None, :]
    return (poles.reshape(-1, n * n) @ coefficients).reshape(-1, m, m)


def frequency_gcv(trial: TrialDesign, spectrum: SegmentSpectrum) -> float:
    """GCV score of ``trial`` on the segment summarised by ``spectrum``.

    Infinite for a design whose smoothed covariance is not positive (the Lyapunov solve of
    an extreme trial band is singular to rounding) or whose influence trace reaches m.
    """
    if not np.all(np.diag(trial.smoothed) > 0.0):
        return np.inf
    model = trial.model
    m = len(model.channels)
    rows = model.observation[:m]
    noise = np.sqrt(np.diag(model.noise_covariance)[:m])  # scaled noise std of each row
    hat = float(np.sum(np.diag(rows @ trial.smoothed @ rows.T) / noise**2))
    if not np.isfinite(hat) or hat >= m:
        return np.inf
    response = measurement_response(trial, spectrum.theta)
    error = np.eye(m)[None] - response * (noise[None, :] / noise[:, None])[None]  # whitened
    # sum over bands of trace(E S E^H) = sum of S_jl (E^H E)_lj
    gram = np.sum(error[:, :, :, None].conj() * error[:, :, None, :], axis=1)  # (E^H E)
    residual = float(np.real(np.sum(gram * np.swapaxes(spectrum.cross, 1, 2))))
    if not np.isfinite(residual):
        return np.inf
    return residual / spectrum.weight / (1.0 - hat / m) ** 2


GCV_CHUNK = 1 << 14  # samples per chunk of a time-domain trial smoothing


def time_domain_gcv(gains: SmootherGains, y: np.ndarray) -> float:
    """The GCV score of the designed smoother on scaled measurements ``y``, shape (m, N).

    The segment smoothed (chunks of ``GCV_CHUNK``, equal to the whole run to rounding)
    with the smoother's warm start and RTS end; infinite where :func:`frequency_gcv` is.
    """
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
