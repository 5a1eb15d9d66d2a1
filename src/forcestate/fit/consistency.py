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

The gain is measured on the data: on every bin where a raw motion channel's
power exceeds ``SNR_FLOOR`` times its noise floor (the median power of the upper
half of its spectrum), the ratio Re(S_est S_raw^*) / |S_raw|^2 of the estimate's
spectrum to the raw channel's is a measurement of G with variance ~ 1 / SNR.  A
weighted least-squares fit of 1 - G = c omega^2 over all measured channels
(weights SNR) gives c; the states are then divided by G(omega) with omega held
at the highest fitted bin (zero phase, by FFT with mirror padding).  The
smoothed trajectory is kinematically consistent (x'' of the smoothed x is the
smoothed x''), so one G serves x, x' and x''.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

SNR_FLOOR = 1.0e3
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
        Highest fitted angular frequency [rad/s]; G is held above it.
    n_bins : int
        Spectral bins in the fit, over all channels.
    channels : tuple of str
        Raw channels compared.
    """

    curvature: float
    omega_max: float
    n_bins: int
    channels: tuple

    def at(self, omega: np.ndarray) -> np.ndarray:
        """G at angular frequencies ``omega`` [rad/s]."""
        w = np.minimum(np.abs(np.asarray(omega, float)), self.omega_max)
        return 1.0 - self.curvature * w**2

    def to_dict(self) -> dict:
        return {
            "curvature_s2": self.curvature,
            "shrinkage_at_band_edge": float(1.0 - self.at(np.array([self.omega_max]))[0]),
            "band_edge_hz": self.omega_max / (2 * np.pi),
            "n_bins": self.n_bins,
            "channels": list(self.channels),
        }


def _ratios(raw: np.ndarray, estimate: np.ndarray, sample_rate: float, trim: int):
    n = raw.size
    segment = slice(trim, n - trim) if n > 4 * trim + 64 else slice(0, n)
    a = np.asarray(raw, float)[segment]
    b = np.asarray(estimate, float)[segment]
    window = np.hanning(a.size)
    spec_a = np.fft.rfft((a - a.mean()) * window)
    spec_b = np.fft.rfft((b - b.mean()) * window)
    omega = 2 * np.pi * np.fft.rfftfreq(a.size, 1.0 / sample_rate)
    power = np.abs(spec_a) ** 2
    floor = max(float(np.median(power[power.size // 2 :])), 1e-300)
    strong = power > SNR_FLOOR * floor
    strong[0] = False
    ratio = np.real(spec_b[strong] * np.conj(spec_a[strong])) / power[strong]
    return omega[strong], ratio, power[strong] / floor


def band_gain(recording, states) -> BandGain | None:
    """Measure the in-band gain of ``states`` against the raw motion channels.

    Parameters
    ----------
    recording : Recording
        The raw channels.
    states : States
        Their estimate.

    Returns
    -------
    BandGain or None
        None when fewer than three bins stand above the noise floor, a channel is
        not finite, or the fitted shrinkage at the band edge exceeds ``MAX_SHRINKAGE``.
    """
    omegas, ratios, weights, used = [], [], [], []
    for channel in CHANNELS:
        raw = getattr(recording, channel)
        if raw is None:
            continue
        estimate = getattr(states, channel)
        if not (np.all(np.isfinite(raw)) and np.all(np.isfinite(estimate))):
            return None
        w, r, snr = _ratios(raw, estimate, states.sample_rate, states.settle_samples)
        omegas.append(w)
        ratios.append(r)
        weights.append(snr)
        used.append(channel)
    if not omegas:
        return None
    w, r, snr = np.concatenate(omegas), np.concatenate(ratios), np.concatenate(weights)
    if w.size < 3:
        return None
    x = w**2
    curvature = float(np.sum(snr * x * (1.0 - r)) / np.sum(snr * x * x))
    gain = BandGain(curvature, float(w.max()), int(w.size), tuple(used))
    if abs(1.0 - gain.at(np.array([gain.omega_max]))[0]) > MAX_SHRINKAGE:
        return None
    return gain


def _divide(values: np.ndarray, gain: BandGain, sample_rate: float) -> np.ndarray:
    values = np.asarray(values, float)
    n = values.size
    size = 1 << int(np.ceil(np.log2(2 * n)))
    mean = float(values.mean())
    padded = np.zeros(size)
    padded[:n] = values - mean
    padded[n : 2 * n] = (values - mean)[::-1]  # mirror: fewer edge effects
    omega = 2 * np.pi * np.fft.rfftfreq(size, 1.0 / sample_rate)
    return np.fft.irfft(np.fft.rfft(padded) / gain.at(omega), n=size)[:n] + mean


def restore_states(states, gain: BandGain):
    """States divided by G(omega) (zero phase); same fields otherwise.

    Parameters
    ----------
    states : States
        Smoothed states.
    gain : BandGain
        From :func:`band_gain`.

    Returns
    -------
    States
    """
    fs = states.sample_rate
    return replace(
        states,
        displacement=_divide(states.displacement, gain, fs),
        velocity=_divide(states.velocity, gain, fs),
        acceleration=_divide(states.acceleration, gain, fs),
    )
