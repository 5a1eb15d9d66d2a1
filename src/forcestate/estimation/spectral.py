"""Spectral states: x, x', x'' from a displacement record alone, by the FFT.

The displacement is differentiated in the frequency domain, x' = IFFT(j w X),
x'' = IFFT(-w^2 X), after an ideal low-pass at ``cutoff``; the force of the same record
is low-passed identically (:func:`spectral_lowpass`) so both sides of the equation of
motion see the same band.  The default cut-off (:func:`default_cutoff`) is 1.25 times the
frequency below which 99.9 % of the force's power lies, a rule applied to the record
being identified only.  The circular transform wraps the record's ends:
``edge_samples`` at each end are marked unreliable (``settle_samples``) and left out of
every fit.

When it is the default
----------------------
For a record whose only motion channel is the displacement and whose force is
band-limited (the cut-off rule lands below 0.45 fs), the spectral derivatives are exact
inside the band, where a Kalman smoother on a kinematic model shrinks the harmonics and
lags; :func:`spectral_is_default` states the rule (used by ``identify --objective
displacement`` when no ``--estimator`` is given).  For records with an accelerometer, or
with broadband force, the smoother (or the paper's observer) stays the default.
"""

from __future__ import annotations

import numpy as np

from forcestate.errors import InputError
from forcestate.estimation.result import States
from forcestate.recording import Recording, Role, check_sample_rate, check_signal

DEFAULT_EDGE_SAMPLES = 1000
POWER_FRACTION = 0.999
CUTOFF_FACTOR = 1.25
BAND_LIMIT = 0.45  # of fs: a cut-off above this is not a band-limited record


def default_cutoff(force, sample_rate: float, fraction: float = POWER_FRACTION) -> float:
    """1.25 times the frequency [Hz] below which ``fraction`` of the force's power lies.

    Parameters
    ----------
    force : array_like, shape (n_samples,)
        Applied force F [N].
    sample_rate : float
        fs [Hz].
    fraction : float
        Power fraction (0.999).

    Returns
    -------
    float
        Cut-off [Hz], at most fs / 2.
    """
    force = np.asarray(force, dtype=float)
    spectrum = np.abs(np.fft.rfft(force - force.mean())) ** 2
    if not spectrum.sum() > 0:
        raise InputError("the force is constant; it carries no excitation")
    freqs = np.fft.rfftfreq(force.size, 1.0 / sample_rate)
    cumulative = np.cumsum(spectrum) / spectrum.sum()
    index = min(int(np.searchsorted(cumulative, fraction)), freqs.size - 1)
    return float(min(CUTOFF_FACTOR * freqs[index], sample_rate / 2))


def spectral_derivative(values, sample_rate: float, cutoff: float, order: int) -> np.ndarray:
    """The ``order``-th derivative of an ideally low-passed signal, by the FFT.

    Parameters
    ----------
    values : ndarray, shape (n_samples,)
        Samples (any unit U).
    sample_rate : float
        fs [Hz].
    cutoff : float
        Ideal low-pass cut-off [Hz].
    order : int
        0 (low-pass only), 1 or 2.

    Returns
    -------
    ndarray, shape (n_samples,)
        [U / s^order].
    """
    values = np.asarray(values, dtype=float)
    freqs = np.fft.rfftfreq(values.size, 1.0 / sample_rate)
    response = (freqs <= cutoff) * (2j * np.pi * freqs) ** order
    if values.size % 2 == 0 and order % 2 == 1:
        response[-1] = 0.0  # the Nyquist bin of an odd derivative is not real
    return np.fft.irfft(np.fft.rfft(values) * response, values.size)


def spectral_lowpass(values, sample_rate: float, cutoff: float) -> np.ndarray:
    """Ideal (FFT) low-pass of a signal at ``cutoff`` [Hz], shape (n_samples,)."""
    return spectral_derivative(values, sample_rate, cutoff, 0)


def spectral_states(
    displacement, sample_rate: float, *, cutoff: float, edge_samples: int = DEFAULT_EDGE_SAMPLES
):
    """Displacement, velocity and acceleration from a displacement record alone.

    Parameters
    ----------
    displacement : array_like, shape (n_samples,)
        Measured displacement x_m [m].
    sample_rate : float
        Sample rate fs [Hz].
    cutoff : float
        Low-pass cut-off [Hz] applied to all three states.
    edge_samples : int
        Samples at each end marked unreliable (wrap-around of the transform); reduced
        to an eighth of the record for short records.

    Returns
    -------
    States
        ``estimator="spectral"``; ``settle_samples = edge_samples``.
    """
    sample_rate = check_sample_rate(sample_rate)
    x = check_signal(displacement, name="displacement")
    if not 0 < cutoff <= sample_rate / 2:
        raise InputError(f"cutoff must be in (0, {sample_rate / 2:g}] Hz, got {cutoff}")
    edge_samples = min(int(edge_samples), x.size // 8)
    if x.size < 64:
        raise InputError(f"{x.size} samples are too few for spectral states (at least 64)")
    states = [spectral_derivative(x, sample_rate, cutoff, order) for order in (0, 1, 2)]
    return States(
        *states,
        sample_rate=sample_rate,
        estimator="spectral",
        channels=("displacement",),
        settle_samples=int(edge_samples),
        warnings=(f"states low-passed at {cutoff:.4g} Hz",),
    )


def spectral_is_default(recording: Recording) -> bool:
    """True when the record has only a displacement channel and a band-limited force."""
    if tuple(recording.motion_roles) != (Role.DISPLACEMENT,):
        return False
    cutoff = default_cutoff(recording.force, recording.sample_rate)
    return cutoff < BAND_LIMIT * recording.sample_rate


def run_spectral(recording: Recording, *, cutoff=None, edge_samples=None, **_unused):
    """The ``spectral`` estimator of :func:`forcestate.estimation.estimate_states`.

    Needs a displacement channel (velocity and acceleration channels are not used).
    The cut-off defaults to :func:`default_cutoff` of the recording's force.
    """
    if recording.displacement is None:
        raise InputError(
            "the spectral estimator needs a displacement channel", source=recording.source
        )
    if cutoff is None:
        cutoff = default_cutoff(recording.force, recording.sample_rate)
    edge = DEFAULT_EDGE_SAMPLES if edge_samples is None else int(edge_samples)
    return spectral_states(
        recording.displacement, recording.sample_rate, cutoff=cutoff, edge_samples=edge
    )


def default_estimator(recording: Recording, objective: str = "equation") -> str:
    """The estimator used when none is named.

    ``spectral`` for the displacement objective on a displacement-only record with a
    band-limited force (:func:`spectral_is_default`), else ``smoother``.
    """
    if objective == "displacement" and spectral_is_default(recording):
        return "spectral"
    return "smoother"


def band_force(recording: Recording, states, estimator_options=None) -> tuple:
    """(force [N], cut-off [Hz] or None): the force low-passed as spectral states are.

    For states of any other estimator the force is returned unchanged with None.
    """
    if states.estimator != "spectral":
        return recording.force, None
    cutoff = (estimator_options or {}).get("cutoff")
    if cutoff is None:
        cutoff = default_cutoff(recording.force, recording.sample_rate)
    return spectral_lowpass(recording.force, recording.sample_rate, cutoff), float(cutoff)
