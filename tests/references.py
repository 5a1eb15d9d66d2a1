"""Reference implementations the tests compare the package with (written apart from it)."""

from __future__ import annotations

import numpy as np


def best_linear_approximation(force, displacement, sample_rate):
    """(k1 [N/m], M [kg]) of the Silverbox's best linear approximation, by scipy.

    The H1 frequency response Pxy / Pxx (Welch, 8192-sample segments) is inverted,
    1 / H = k1 - M w^2 + j b1 w, and its real part fitted over 5-150 Hz where the
    coherence exceeds 0.9: a frequency-domain estimate independent of the package's
    time-domain equation error.
    """
    from scipy import signal

    freqs, pxy = signal.csd(force, displacement, fs=sample_rate, nperseg=8192)
    _, pxx = signal.welch(force, fs=sample_rate, nperseg=8192)
    _, coherence = signal.coherence(force, displacement, fs=sample_rate, nperseg=8192)
    band = (freqs > 5.0) & (freqs < 150.0) & (coherence > 0.9)
    omega = 2 * np.pi * freqs[band]
    inverse = (pxx / pxy)[band]
    design = np.column_stack([np.ones(omega.size), -(omega**2)])
    k1, mass = np.linalg.lstsq(design, inverse.real, rcond=None)[0]
    return float(k1), float(mass)
