"""Spectral states: x, x', x'' from a displacement record alone, by the FFT.

The displacement is differentiated in the frequency domain, x' = IFFT(j w X),
x'' = IFFT(-w^2 X), after an ideal low-pass at ``cutoff``; the force of the same record
is low-passed identically (:func:`spectral_lowpass`) so both sides of the equation of
motion see the same band.  The circular transform wraps the record's ends:
``edge_samples`` at each end are marked unreliable (``settle_samples``) and left out of
every fit.

The default cut-off
-------------------
A nonlinear joint answers a band-limited force with harmonics: a cubic spring driven at
10 Hz moves at 30, 50, 70 Hz too, and k3 x^3 is balanced there by M x'' + k1 x + b1 x'
of those harmonics.  Cutting them off (the force's band alone, 13 Hz for a 10 Hz
modulated sine) leaves k3 x_low^3 with harmonics nothing else in the low-passed equation
has, and biases k3 (to a third of its value on a noise-free 10 Hz cubic record).
:func:`default_cutoff` therefore keeps the displacement's own content: the highest
frequency up to 0.45 fs at which the displacement's Hann-windowed periodogram stands
``NOISE_MARGIN`` (100, 20 dB) above its noise floor (the median of the periodogram
above the force's band, where only harmonic lines and noise lie; a line of pure noise
passes 100 x the median with probability 2^-100), and at least the force's band
(:func:`force_band_cutoff`: 1.25 times the frequency below which 99.9 % of the force's
power lies).  A linear joint's record, whose displacement above the force's band is
noise, keeps the band; a noise-free record keeps its harmonics to the rounding floor.
The states' warning says where the cut-off lies and what the displacement loses above it.

When it is the default
----------------------
For a record whose only motion channel is the displacement and whose force is
band-limited (:func:`force_band_cutoff` below 0.45 fs), the spectral derivatives are exact
inside the band, where a Kalman smoother on a kinematic model shrinks the harmonics and
lags; :func:`spectral_is_default` states the rule (used by ``identify --objective
displacement`` when no ``--estimator`` is given).  For records with an accelerometer, or
with broadband force, the smoother (or the paper's observer) stays the default.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forcestate.errors import InputError
from forcestate.estimation.result import States
from forcestate.recording import Recording, Role, check_sample_rate, check_signal

DEFAULT_EDGE_SAMPLES = 1000
POWER_FRACTION = 0.999
CUTOFF_FACTOR = 1.25
BAND_LIMIT = 0.45  # of fs: a cut-off above this is not a band-limited record
NOISE_MARGIN = 100.0  # a periodogram line this far above the noise floor is content


def force_band_cutoff(force, sample_rate: float, fraction: float = POWER_FRACTION) -> float:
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


@dataclass(frozen=True)
class DisplacementContent:
    """Where a displacement record's spectrum stands above its noise floor.

    Attributes
    ----------
    band : float
        The force's band [Hz] (:func:`force_band_cutoff`): the floor is read above it.
    top : float
        Highest frequency [Hz] (up to 0.45 fs) at which the periodogram is at least
        ``NOISE_MARGIN`` times the floor; ``band`` when none is, or when the band reaches
        0.45 fs (a broadband record: no floor is read).
    power : ndarray
        Hann-windowed periodogram of the mean-removed displacement [m^2].
    freqs : ndarray
        Its frequencies [Hz].
    sample_rate : float
        fs [Hz].
    """

    band: float
    top: float
    power: np.ndarray
    freqs: np.ndarray
    sample_rate: float

    def share_above(self, frequency: float) -> float:
        """Share of the displacement's (windowed) power above ``frequency`` [Hz]."""
        total = float(self.power.sum())
        return float(self.power[self.freqs > frequency].sum()) / total if total > 0 else 0.0


def displacement_content(displacement, sample_rate: float, band: float) -> DisplacementContent:
    """The displacement's spectrum and the highest frequency at which it is content.

    Parameters
    ----------
    displacement : array_like, shape (n_samples,)
        Measured displacement x_m [m].
    sample_rate : float
        fs [Hz].
    band : float
        The force's band [Hz]; the noise floor is the median periodogram above it.

    Returns
    -------
    DisplacementContent
    """
    x = np.asarray(displacement, dtype=float)
    power = np.abs(np.fft.rfft((x - x.mean()) * np.hanning(x.size))) ** 2
    freqs = np.fft.rfftfreq(x.size, 1.0 / sample_rate)
    above_band = freqs > band
    top = float(band)
    if band < BAND_LIMIT * sample_rate and np.count_nonzero(above_band) > 0:
        # a noise-free record's floor is rounding: never below eps^2 of the peak
        floor = max(float(np.median(power[above_band])), np.finfo(float).eps ** 2 * power.max())
        content = np.flatnonzero(
            above_band & (power > NOISE_MARGIN * floor) & (freqs <= BAND_LIMIT * sample_rate)
        )
        if content.size:
            top = max(top, float(freqs[content[-1]]))
    return DisplacementContent(float(band), top, power, freqs, float(sample_rate))


def default_cutoff(force, displacement, sample_rate: float) -> float:
    """The default cut-off [Hz]: the displacement's content above its noise floor (the
    response's harmonics), at least the force's band (see the module docstring).

    Parameters
    ----------
    force : array_like, shape (n_samples,)
        Applied force F [N].
    displacement : array_like, shape (n_samples,)
        Measured displacement x_m [m].
    sample_rate : float
        fs [Hz].

    Returns
    -------
    float
        Cut-off [Hz], at most fs / 2.
    """
    band = force_band_cutoff(force, sample_rate)
    return displacement_content(displacement, sample_rate, band).top


def cutoff_warning(content: DisplacementContent, cutoff: float, given: bool) -> str:
    """The states' warning: where they are low-passed and what the displacement loses."""
    share = content.share_above(cutoff)
    head = f"states low-passed at {cutoff:.4g} Hz"
    if content.top > cutoff:
        return (
            f"{head}{' (as given)' if given else ''}: the displacement's spectrum stands "
            f"above its noise floor up to {content.top:.4g} Hz, so {share:.2g} of its power "
            "is removed with the response's harmonics; the coefficients of nonlinear terms "
            "(which balance those harmonics) are biased"
        )
    if content.band >= BAND_LIMIT * content.sample_rate:
        why = "the force's band reaches 0.45 fs: no noise floor is read"
    elif given:
        why = "as given; the displacement's spectrum is at its noise floor above "
        why += f"{content.top:.4g} Hz"
    elif content.top > content.band:
        why = "where the displacement's spectrum meets its noise floor"
    else:
        why = "the force's band; above it the displacement's spectrum is at its noise floor"
    return f"{head} ({why}): {share:.2g} of the displacement's power lies above it"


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
    displacement,
    sample_rate: float,
    *,
    cutoff: float,
    edge_samples: int = DEFAULT_EDGE_SAMPLES,
    band: float | None = None,
    given: bool = True,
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
    band : float, optional
        The force's band [Hz] (:func:`force_band_cutoff`) above which the warning reads
        the displacement's noise floor; default ``cutoff``.
    given : bool
        Whether ``cutoff`` was given rather than the default (said in the warning).

    Returns
    -------
    States
        ``estimator="spectral"``; ``settle_samples = edge_samples``; the warning
        (:func:`cutoff_warning`) says where the displacement's content ends.
    """
    sample_rate = check_sample_rate(sample_rate)
    x = check_signal(displacement, name="displacement")
    if not 0 < cutoff <= sample_rate / 2:
        raise InputError(f"cutoff must be in (0, {sample_rate / 2:g}] Hz, got {cutoff}")
    edge_samples = min(int(edge_samples), x.size // 8)
    if x.size < 64:
        raise InputError(f"{x.size} samples are too few for spectral states (at least 64)")
    states = [spectral_derivative(x, sample_rate, cutoff, order) for order in (0, 1, 2)]
    content = displacement_content(x, sample_rate, cutoff if band is None else band)
    return States(
        *states,
        sample_rate=sample_rate,
        estimator="spectral",
        channels=("displacement",),
        settle_samples=int(edge_samples),
        warnings=(cutoff_warning(content, cutoff, given),),
    )


def spectral_is_default(recording: Recording) -> bool:
    """True when the record has only a displacement channel and a band-limited force."""
    if tuple(recording.motion_roles) != (Role.DISPLACEMENT,):
        return False
    cutoff = force_band_cutoff(recording.force, recording.sample_rate)
    return cutoff < BAND_LIMIT * recording.sample_rate


def run_spectral(recording: Recording, *, cutoff=None, edge_samples=None, **_unused):
    """The ``spectral`` estimator of :func:`forcestate.estimation.estimate_states`.

    Needs a displacement channel (velocity and acceleration channels are not used).
    The cut-off defaults to :func:`default_cutoff` of the recording's force and
    displacement.
    """
    if recording.displacement is None:
        raise InputError(
            "the spectral estimator needs a displacement channel", source=recording.source
        )
    band = force_band_cutoff(recording.force, recording.sample_rate)
    given = cutoff is not None
    if not given:
        cutoff = displacement_content(recording.displacement, recording.sample_rate, band).top
    edge = DEFAULT_EDGE_SAMPLES if edge_samples is None else int(edge_samples)
    return spectral_states(
        recording.displacement,
        recording.sample_rate,
        cutoff=cutoff,
        edge_samples=edge,
        band=band,
        given=given,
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
        cutoff = default_cutoff(recording.force, recording.displacement, recording.sample_rate)
    return spectral_lowpass(recording.force, recording.sample_rate, cutoff), float(cutoff)
