"""Undo the in-band shrinkage of smoothed states (a bias of the fit, not a variance).

A smoother is a low-pass filter: in the test band it returns each sinusoidal
component of the motion times a gain G(omega) slightly below one.  Measured on
the cubic benchmark joint (1 % noise, GCV jerk intensity) the gain of the
smoothed trajectory is G = 1 - c omega^2 with 1 - G = 2e-4 at the 10 Hz carrier
and 2e-3, 5e-3, 1e-2, 2e-2 at its 3rd, 5th, 7th, 9th harmonics.  The force is not
smoothed, and the harmonics of a nonlinear joint are present in x, x', x'' but
balanced in F by the nonlinear terms: the shrunk harmonics leave a residual
correlated with x and x^3, so k1 comes out high and k3 low by about one standard
error in a 6 s record.  No covariance can cover that; the states must be
restored.

The gain is designed, not measured: the steady-state smoother is a linear
time-invariant filter, and its response to a kinematically consistent sinusoid
(displacement e^{j omega t}, velocity j omega e^{j omega t}, acceleration
-omega^2 e^{j omega t} on the measured rows) is evaluated from its matrices
(:func:`smoother_response`).  The band where it matters is read from the data: the
bins where a raw motion channel's Welch power (bounded segments,
:func:`forcestate.signals.welch_density`) exceeds ``SNR_FLOOR`` times its noise floor
(the median power of the upper half of its spectrum).  A least-squares fit of
1 - G = c omega^2 over those bins (weights SNR, G of the state of that channel)
gives c, and omega_max is the highest of them.  The states are then multiplied by
the zero-phase 5-tap FIR 1 + u + u^2, u = c (2 sin(omega h / 2) / h)^2, which is
1 / G(omega) to third order in 1 - G in the band (and a gain of at most
1 + u + u^2 at the Nyquist frequency, where the smoother has removed the content).
Both steps cost O(n) with a bounded constant, whatever the record length.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

SNR_FLOOR = 1.0e3  # over the noise floor, in a spectrum of the whole record
MIN_SEGMENT_SNR = 100.0  # over the noise floor, in the averaged spectrum of segments
MAX_SHRINKAGE = 0.1
CHANNELS = ("displacement", "velocity", "acceleration")


@dataclass(frozen=True)
class BandGain:
    """The in-band gain G(omega) = 1 - c omega^2 of smoothed states.

    Attributes
    ----------
    curvature : float
        c [s^2].
    omega_max : float
        Highest fitted angular frequency [rad/s] (the band edge reported).
    n_bins : int
        Spectral bins in the fit, over all channels.
    channels : tuple of str
        Raw channels compared.
    """

    curvature: float
    omega_max: float
    n_bins: int
    channels: tuple[str, ...]

    def at(self, omega: np.ndarray) -> np.ndarray:
        """The fitted G = 1 - c omega^2 at angular frequencies ``omega`` [rad/s]."""
        return 1.0 - self.curvature * np.asarray(omega, float) ** 2

    def to_dict(self) -> dict:
        return {
            "curvature_s2": self.curvature,
            "shrinkage_at_band_edge": float(1.0 - self.at(np.array([self.omega_max]))[0]),
            "band_edge_hz": self.omega_max / (2 * np.pi),
            "n_bins": self.n_bins,
            "channels": list(self.channels),
        }


def smoother_response(gains, omega: np.ndarray) -> dict:
    """Gain of each smoothed state for a kinematically consistent sinusoid.

    Parameters
    ----------
    gains : SmootherGains
        The designed smoother.
    omega : ndarray, shape (n_freq,)
        Angular frequencies [rad/s], above zero and below the Nyquist frequency.

    Returns
    -------
    dict of str to ndarray, shape (n_freq,), complex
        ``displacement``, ``velocity``, ``acceleration``: the estimate of that state over
        its true value when the motion is exp(j omega t) and the measured channels are
        exactly its derivatives (the smoother's in-band gain; 1 for a perfect smoother).
    """
    modal = gains._modal
    n, m = gains.n_states, len(gains.channels)
    scale, rows = modal["scale"], modal["observation"]
    # the steady-state recursions in scaled units (time in samples), as smoother_apply runs
    # them; the rows past the measured ones are the drift pseudo-measurement x = 0 (scale c)
    row_scale = np.concatenate([modal["input_scale"], np.full(rows.shape[0] - m, scale[0])])
    kalman = gains.kalman_gain * row_scale[None, :] / scale[:, None]
    smoother = gains.smoother_gain * scale[None, :] / scale[:, None]
    transition = modal["transition"]
    forward = (np.eye(n) - kalman @ rows) @ transition
    theta = np.asarray(omega, float) / gains.sample_rate
    z = np.exp(1j * theta)[:, None, None]
    eye = np.eye(n)[None]
    orders = np.array([CHANNELS.index(name) for name in gains.channels])
    measured = (1j * theta[:, None]) ** orders[None, :]  # scaled rows: (j theta)^order x / c
    filtered = np.linalg.solve(eye - forward[None] / z, kalman[None, :, :m] @ measured[..., None])
    smoothed = np.linalg.solve(eye - smoother[None] * z, (eye - smoother @ transition) @ filtered)
    smoothed = smoothed[..., 0]
    return {name: smoothed[:, order] / (1j * theta) ** order for order, name in enumerate(CHANNELS)}


def _strong_bins(raw: np.ndarray, sample_rate: float):
    """Angular frequencies [rad/s] and SNR of the bins where ``raw`` stands above its floor.

    A line's power over the noise floor grows with the segment length: the threshold is
    ``SNR_FLOOR`` scaled from the whole record to one segment (the detection a spectrum of
    the whole record would make), and at least ``MIN_SEGMENT_SNR``.
    """
    from forcestate.signals import median, welch_density

    segment = 2 * int(min(4096, max(128, raw.size // 16)))
    if raw.size < segment:
        return np.zeros(0), np.zeros(0)
    freqs, power = welch_density(raw, sample_rate, segment, max_segments=64)
    floor = max(median(power[power.size // 2 :]), 1e-300)
    threshold = max(SNR_FLOOR * segment / raw.size, MIN_SEGMENT_SNR)
    strong = power > threshold * floor
    strong[0] = False
    return 2 * np.pi * freqs[strong], power[strong] / floor


def band_gain(recording, states) -> BandGain | None:
    """The in-band gain of the smoother that produced ``states``, over the record's band.

    Parameters
    ----------
    recording : Recording
        The raw channels (their spectra give the band).
    states : States
        Smoothed states carrying their design (``states.design``).

    Returns
    -------
    BandGain or None
        None when the states carry no smoother design (the observer's states carry the
        observer's, which has no in-band gain to restore), a channel is not finite, fewer
        than three bins stand above the noise floor, or the fitted shrinkage at the band
        edge exceeds ``MAX_SHRINKAGE``.
    """
    design = getattr(states, "design", None)
    if design is None or states.estimator != "smoother":
        return None
    omegas, shrinkage, weights, used = [], [], [], []
    for channel in CHANNELS:
        raw = getattr(recording, channel)
        if raw is None:
            continue
        if not np.all(np.isfinite(raw)):
            return None
        w, snr = _strong_bins(raw, states.sample_rate)
        if w.size:
            omegas.append(w)
            shrinkage.append(1.0 - np.real(smoother_response(design, w)[channel]))
            weights.append(snr)
        used.append(channel)
    if not omegas:
        return None
    w, r, snr = np.concatenate(omegas), np.concatenate(shrinkage), np.concatenate(weights)
    if w.size < 3:
        return None
    x = w**2
    curvature = float(np.sum(snr * x * r) / np.sum(snr * x * x))
    gain = BandGain(curvature, float(w.max()), int(w.size), tuple(used))
    if abs(1.0 - gain.at(np.array([gain.omega_max]))[0]) > MAX_SHRINKAGE:
        return None
    return gain


def _taps(gain: BandGain, sample_rate: float) -> np.ndarray:
    """The 5 taps of 1 + u + u^2, u = -c (second difference) / h^2."""
    u = gain.curvature * sample_rate**2
    # u applied twice: (-[1, -2, 1])^2 = [1, -4, 6, -4, 1]
    taps = np.array([0.0, 0.0, 1.0, 0.0, 0.0])
    taps += u * np.array([0.0, -1.0, 2.0, -1.0, 0.0])
    taps += u * u * np.array([1.0, -4.0, 6.0, -4.0, 1.0])
    return taps


def restore_piece(values, gain: BandGain, sample_rate: float, before, after, out=None):
    """The restoration of a stretch of a longer record: ``values`` (shape (n,), n >= 1) times
    the FIR of :func:`restore_states`, given the two samples before it and the two after it
    in the record (``before``: values[-2], values[-1]; ``after``: values[n], values[n + 1];
    past a record end, its odd reflection as :func:`restore_states` pads).  Pieces restored
    with their context join into the restoration of the whole record, sample for sample
    (the streamed smoother's chunks, :mod:`forcestate.stream.smoother`)."""
    from forcestate.fit.restore_kernel import five_taps

    values = np.ascontiguousarray(values, dtype=float)
    out = np.empty(values.size) if out is None else out
    before, after = np.asarray(before, float), np.asarray(after, float)
    five_taps(values, _taps(gain, sample_rate), before, after, out)
    return out


def _restore(values: np.ndarray, gain: BandGain, sample_rate: float, out=None) -> np.ndarray:
    """``values`` times the zero-phase FIR 1 + u + u^2, u = -c (second difference) / h^2.

    ``out`` may be ``values`` itself (in place): one compiled pass that keeps the two
    samples behind as they were (:func:`~forcestate.fit.restore_kernel.five_taps`).
    """
    taps = _taps(gain, sample_rate)  # the ends padded by odd reflection
    values = np.asarray(values, float)
    n = values.size
    out = np.empty(n) if out is None else out
    if n < 3:
        padded = np.pad(values, 2, mode="reflect", reflect_type="odd")
        out[:] = np.convolve(padded, taps, mode="valid")
        return out
    # numpy's odd reflection (np.pad(values, 2, "reflect", reflect_type="odd")) at each end;
    # np.convolve(padded, taps, "valid") in one compiled pass (numpy's convolve makes a call
    # per output sample: 0.7 s for 1e7 samples), the products summed in its order
    before = 2.0 * values[0] - values[[2, 1]]
    after = 2.0 * values[-1] - values[[-2, -3]]
    return restore_piece(values, gain, sample_rate, before, after, out=out)


def restore_states(states, gain: BandGain, *, in_place: bool = False):
    """States divided by G(omega) (zero phase, to third order in 1 - G); same fields otherwise.

    Parameters
    ----------
    states : States
        Smoothed states.
    gain : BandGain
        From :func:`band_gain`.
    in_place : bool
        Overwrite the arrays of ``states`` (which must be writeable and not needed as
        they were) instead of allocating three new ones.

    Returns
    -------
    States
    """
    fs = states.sample_rate

    def restored(values):
        return _restore(values, gain, fs, out=values if in_place else None)

    return replace(
        states,
        displacement=restored(states.displacement),
        velocity=restored(states.velocity),
        acceleration=restored(states.acceleration),
        gain_restored=True,
    )
