"""Estimated states and the estimator dispatcher."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forcestate.errors import InputError
from forcestate.estimation.observer import ObserverGains, observer_gains, run_observer
from forcestate.estimation.result import States
from forcestate.recording import Recording, Role, check_recording
from forcestate.signals import power_frequency
from forcestate.threads import on_one_blas_thread

EXACT_SPECTRUM_LIMIT = 1 << 22  # records up to this long: the spectrum of the whole force
SPECTRUM_SEGMENT = 1 << 16  # longer ones: the mean periodogram of segments this long


def segment_power_frequency(read, n_samples: int, sample_rate: float, fraction: float) -> float:
    """Frequency [Hz] below which ``fraction`` of the force's power lies, read in pieces.

    The one definition of every engine (the observer's design frequency): up to
    ``EXACT_SPECTRUM_LIMIT`` samples the force is read whole and
    :func:`forcestate.signals.power_frequency` takes its spectrum (the whole record's
    periodogram up to 2^21 samples, its 32 Hann-windowed blocks beyond); past that the
    mean periodogram of its consecutive ``SPECTRUM_SEGMENT``-sample segments (each
    mean-removed), at a cost that does not grow faster than the record.

    Parameters
    ----------
    read : callable
        ``read(start, stop)``: the force [N] of samples start:stop, shape (stop - start,).
    n_samples : int
        Length of the record.
    sample_rate : float
        fs [Hz].
    fraction : float
        Share of the power below the returned frequency.
    """
    if n_samples <= EXACT_SPECTRUM_LIMIT:
        return power_frequency(read(0, n_samples), sample_rate, fraction)
    power = np.zeros(SPECTRUM_SEGMENT // 2 + 1)
    for start in range(0, n_samples - SPECTRUM_SEGMENT + 1, SPECTRUM_SEGMENT):
        segment = np.asarray(read(start, start + SPECTRUM_SEGMENT), dtype=float)
        power += np.abs(np.fft.rfft(segment - segment.mean())) ** 2
    if power.sum() == 0:
        raise InputError("the force channel is constant; it carries no excitation")
    freqs = np.fft.rfftfreq(SPECTRUM_SEGMENT, 1.0 / sample_rate)
    cumulative = np.cumsum(power) / power.sum()
    return float(freqs[min(np.searchsorted(cumulative, fraction), freqs.size - 1)]) or freqs[1]


def highest_test_frequency(force: np.ndarray, sample_rate: float, fraction: float = 0.99):
    """Frequency [Hz] below which ``fraction`` of the force's power lies (default 99 %):
    :func:`segment_power_frequency` of the force in memory."""
    force = np.asarray(force)
    return segment_power_frequency(lambda a, b: force[a:b], force.size, sample_rate, fraction)


@dataclass(frozen=True)
class DesignedObserver(ObserverGains):
    """The observer's gains with the test frequency they were designed for.

    Attributes
    ----------
    test_frequency : float
        f_max [Hz] the poles were placed from (given, or :func:`highest_test_frequency`);
        the JSON ``options.test_frequency`` of every engine.
    """

    test_frequency: float = float("nan")

    @classmethod
    def of(cls, gains: ObserverGains, test_frequency: float) -> DesignedObserver:
        """``gains`` with the frequency ``test_frequency`` [Hz] it was designed for."""
        fields = {name: getattr(gains, name) for name in ObserverGains.__dataclass_fields__}
        return cls(**fields, test_frequency=float(test_frequency))


def _observer(
    recording: Recording, *, test_frequency=None, gains=None, augmented=True, **_unused
) -> States:
    if recording.acceleration is None or recording.displacement is None:
        present = ", ".join(role.value for role in recording.motion_roles)
        raise InputError(
            f"the observer needs acceleration and displacement channels; found {present}",
            source=recording.source,
        )
    outputs = ("displacement", "velocity") if recording.velocity is not None else ("displacement",)
    f_max = test_frequency or highest_test_frequency(recording.force, recording.sample_rate)
    design = observer_gains(
        f_max, recording.sample_rate, augmented=augmented, outputs=outputs, gains=gains
    )
    design = DesignedObserver.of(design, f_max)
    result = run_observer(
        design, recording.acceleration, recording.displacement, recording.velocity
    )
    settle = min(design.settle_samples, recording.n_samples // 4)
    return States(
        displacement=result["displacement"],
        velocity=result["velocity"],
        acceleration=result["acceleration"],
        sample_rate=recording.sample_rate,
        estimator="observer",
        channels=tuple(role.value for role in recording.motion_roles),
        bias=result["bias"],
        settle_samples=settle,
        warnings=tuple(_observer_warnings(recording, design, result, settle)),
        design=design,  # written as estimation.gains; the gain restoration reads smoothers only
    )


def observer_noise_levels(read, channels, n_samples: int, sample_rate: float) -> dict:
    """The observer's channels' noise levels (SI) on the middle ``EXACT_SPECTRUM_LIMIT``
    samples (:func:`forcestate.estimation.observer_noise.segment_noise_levels`): one
    definition for the record read whole and streamed (``read(name, lo, hi)``)."""
    from forcestate.estimation.observer_noise import segment_noise_levels

    return segment_noise_levels(read, channels, n_samples, sample_rate, EXACT_SPECTRUM_LIMIT)


def _observer_warnings(recording: Recording, design, result: dict, settle: int) -> list[str]:
    """:func:`forcestate.estimation.observer_noise.observer_noise_warnings` of an observer
    run on the samples past ``settle``, the channels' noise levels on the segment every
    engine reads them from (:func:`forcestate.estimation.observer_noise.segment_noise_levels`)."""
    from forcestate.estimation.observer_noise import observer_noise_warnings

    noise = observer_noise_levels(
        lambda name, lo, hi: getattr(recording, name)[lo:hi],
        ("acceleration", *design.outputs),
        recording.n_samples,
        recording.sample_rate,
    )
    used = np.zeros(recording.n_samples, dtype=bool)
    used[settle:] = True
    return observer_noise_warnings(
        design, noise, result["displacement"], result["velocity"], recording.force, used
    )


def _smoother(recording: Recording, **options) -> States:
    from forcestate.estimation.smoother import smoother_states

    return smoother_states(recording, **options)


def _true(recording: Recording, **_unused) -> States:
    missing = [
        r.value
        for r in (Role.DISPLACEMENT, Role.VELOCITY, Role.ACCELERATION)
        if r not in recording.channels
    ]
    if missing:
        raise InputError(
            f"estimator 'none' needs every state measured; missing {missing}",
            source=recording.source,
        )
    return States(
        recording.displacement,
        recording.velocity,
        recording.acceleration,
        recording.sample_rate,
        "none",
        channels=tuple(r.value for r in recording.motion_roles),
    )


def _spectral(recording: Recording, **options) -> States:
    from forcestate.estimation.spectral import run_spectral

    return run_spectral(recording, **options)


ESTIMATORS = {
    "observer": _observer,
    "smoother": _smoother,
    "none": _true,
    "spectral": _spectral,
}


@on_one_blas_thread
def estimate_states(recording: Recording, estimator: str = "smoother", **options) -> States:
    """Estimate (x, x', x'') from a recording's motion channels.

    Parameters
    ----------
    recording : Recording
        Measured channels; which ones are used is decided from those present.
    estimator : str
        ``"observer"`` (the paper's filter), ``"smoother"`` (steady-state Kalman filter and
        RTS smoother, any channels), ``"none"`` (all states measured) or ``"spectral"``
        (FFT derivatives of the displacement, :mod:`forcestate.estimation.spectral`).
    **options
        Passed to the estimator (``test_frequency`` [Hz], ``gains``, ``augmented``).

    Returns
    -------
    States
    """
    recording = check_recording(recording, caller="estimate_states")
    try:
        function = ESTIMATORS[estimator]
    except KeyError:
        raise InputError(
            f"unknown estimator '{estimator}'; choose from {', '.join(ESTIMATORS)}"
        ) from None
    return function(recording, **options)
