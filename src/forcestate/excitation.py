"""Excitation signals: the paper's modulated sinusoid and linear sine sweeps.

The modulated sinusoid rises from zero amplitude to its peak and back to zero, so
the state trajectory spirals out through the (x, x') plane and back in, spanning
the state space twice (Fig. 3 of the paper).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forcestate.errors import InputError
from forcestate.recording import check_sample_rate


@dataclass(frozen=True)
class Excitation:
    """A sampled force signal.

    Attributes
    ----------
    force : ndarray, shape (n_samples,)
        Applied force [N].
    sample_rate : float
        Sample rate fs [Hz].
    kind : str
        ``"modulated_sine"`` or ``"sweep"``.
    frequency : float
        Carrier frequency [Hz] (the end frequency of a sweep).
    amplitude : float
        Peak force [N].
    """

    force: np.ndarray
    sample_rate: float
    kind: str
    frequency: float
    amplitude: float

    @property
    def time(self) -> np.ndarray:
        """Sample times [s], shape (n_samples,)."""
        return np.arange(self.force.size) / self.sample_rate

    def to_dict(self) -> dict:
        return {
            "kind": self.kind,
            "frequency": {"value": self.frequency, "unit": "Hz"},
            "amplitude": {"value": self.amplitude, "unit": "N"},
            "sample_rate": {"value": self.sample_rate, "unit": "Hz"},
            "n_samples": int(self.force.size),
        }


def _positive(value: float, name: str) -> float:
    value = float(value)
    if not np.isfinite(value) or value <= 0.0:
        raise InputError(f"{name} must be finite and positive, got {value!r}")
    return value


def modulated_sine(
    frequency: float, amplitude: float, cycles: float, sample_rate: float
) -> Excitation:
    """The paper's modulated sinusoid, F(t) = A sin(pi t / T) sin(2 pi f t).

    The half-sine envelope rises from zero to ``amplitude`` at mid-record and returns
    to zero at T = cycles / frequency, so the state space is spanned twice.

    Parameters
    ----------
    frequency : float
        Carrier frequency f [Hz]; choose it well below the first natural frequency.
    amplitude : float
        Peak force A [N].
    cycles : float
        Number of carrier cycles in the record.
    sample_rate : float
        Sample rate fs [Hz]; the paper samples at 100 f.

    Returns
    -------
    Excitation
    """
    frequency = _positive(frequency, "frequency")
    amplitude = _positive(amplitude, "amplitude")
    cycles = _positive(cycles, "cycles")
    sample_rate = check_sample_rate(sample_rate)
    if sample_rate <= 2.0 * frequency:
        raise InputError(
            f"sample rate {sample_rate} Hz must exceed twice the frequency {frequency} Hz"
        )
    duration = cycles / frequency
    n_samples = round(duration * sample_rate) + 1
    time = np.arange(n_samples) / sample_rate
    envelope = np.sin(np.pi * np.clip(time / duration, 0.0, 1.0))
    force = amplitude * envelope * np.sin(2.0 * np.pi * frequency * time)
    return Excitation(force, sample_rate, "modulated_sine", frequency, amplitude)


def sine_sweep(
    start_frequency: float,
    end_frequency: float,
    amplitude: float,
    duration: float,
    sample_rate: float,
    taper: float = 0.05,
) -> Excitation:
    """A linear sine sweep with cosine tapers at both ends.

    Parameters
    ----------
    start_frequency, end_frequency : float
        Instantaneous frequency at the start and the end [Hz].
    amplitude : float
        Force amplitude [N].
    duration : float
        Length of the record [s].
    sample_rate : float
        Sample rate fs [Hz].
    taper : float
        Fraction of the duration tapered in and out (Tukey window), 0 <= taper < 1.
    """
    from scipy import signal

    start_frequency = _positive(start_frequency, "start frequency")
    end_frequency = _positive(end_frequency, "end frequency")
    amplitude = _positive(amplitude, "amplitude")
    duration = _positive(duration, "duration")
    sample_rate = check_sample_rate(sample_rate)
    if sample_rate <= 2.0 * max(start_frequency, end_frequency):
        raise InputError("sample rate must exceed twice the highest sweep frequency")
    if not 0.0 <= taper < 1.0:
        raise InputError(f"taper must be in [0, 1), got {taper}")
    n_samples = round(duration * sample_rate) + 1
    time = np.arange(n_samples) / sample_rate
    carrier = signal.chirp(
        time, start_frequency, duration, end_frequency, method="linear", phi=-90.0
    )
    window = signal.windows.tukey(n_samples, alpha=2 * taper) if taper > 0 else 1.0
    return Excitation(amplitude * window * carrier, sample_rate, "sweep", end_frequency, amplitude)
