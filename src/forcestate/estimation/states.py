"""Estimated states and the estimator dispatcher."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from forcestate.errors import InputError
from forcestate.estimation.observer import observer_gains, run_observer
from forcestate.recording import Recording, Role
from forcestate.signals import power_frequency

_NOISE_UNITS = {"displacement": "m", "velocity": "m/s", "acceleration": "m/s^2"}


@dataclass(frozen=True)
class States:
    """Estimated full state of the joint.

    Attributes
    ----------
    displacement : ndarray, shape (n_samples,)
        Estimated relative displacement x [m].
    velocity : ndarray, shape (n_samples,)
        Estimated relative velocity x' [m/s].
    acceleration : ndarray, shape (n_samples,)
        Estimated acceleration x'' [m/s^2].
    sample_rate : float
        Sample rate fs [Hz].
    estimator : str
        Which estimator produced them (``"observer"``, ``"smoother"``, ``"true"``).
    channels : tuple of str
        Measured channels used.
    displacement_std, velocity_std, acceleration_std : float or None
        Steady-state standard deviations of the estimates [m], [m/s], [m/s^2], when known.
    bias : ndarray, shape (n_samples,) or None
        Estimated accelerometer bias [m/s^2].
    settle_samples : int
        Leading samples still affected by the estimator's start-up transient.
    warnings : tuple of str
        Anything the user should know about these estimates.
    noise_levels : tuple of (str, float)
        (channel, noise standard deviation [m], [m/s], [m/s^2]) the estimator used, given
        or estimated; empty when the estimator has no noise model.
    noise_methods : tuple of (str, str)
        (channel, how its noise level was found: ``"given"``, ``"spectrum"`` or
        ``"fourth difference"``).
    jerk_intensity : float or None
        White-jerk intensity of the smoother's kinematic model [m^2/s^5].
    """

    displacement: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    sample_rate: float
    estimator: str
    channels: tuple = ()
    displacement_std: float | None = None
    velocity_std: float | None = None
    acceleration_std: float | None = None
    bias: np.ndarray | None = None
    settle_samples: int = 0
    warnings: tuple = field(default_factory=tuple)
    noise_levels: tuple = ()
    noise_methods: tuple = ()
    jerk_intensity: float | None = None

    @property
    def n_samples(self) -> int:
        return self.displacement.size

    def valid_mask(self) -> np.ndarray:
        """True for samples past the start-up transient (and before the end, for smoothers)."""
        mask = np.ones(self.n_samples, dtype=bool)
        mask[: self.settle_samples] = False
        return mask

    def to_dict(self) -> dict:
        def std(value, unit):
            return None if value is None else {"value": value, "unit": unit}

        return {
            "estimator": self.estimator,
            "channels": list(self.channels),
            "displacement_std": std(self.displacement_std, "m"),
            "velocity_std": std(self.velocity_std, "m/s"),
            "acceleration_std": std(self.acceleration_std, "m/s^2"),
            "mean_bias": None
            if self.bias is None
            else {"value": float(np.mean(self.bias[self.settle_samples :])), "unit": "m/s^2"},
            "settle_samples": self.settle_samples,
            "noise": {
                name: {
                    "value": float(value),
                    "unit": _NOISE_UNITS.get(name, ""),
                    "method": dict(self.noise_methods).get(name, "given"),
                }
                for name, value in self.noise_levels
            },
            "jerk_intensity": None
            if self.jerk_intensity is None
            else {"value": float(self.jerk_intensity), "unit": "m^2/s^5"},
            "warnings": list(self.warnings),
        }


def highest_test_frequency(force: np.ndarray, sample_rate: float, fraction: float = 0.99):
    """Frequency [Hz] below which ``fraction`` of the force's power lies (default 99 %)."""
    return power_frequency(force, sample_rate, fraction)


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
    result = run_observer(
        design, recording.acceleration, recording.displacement, recording.velocity
    )
    return States(
        displacement=result["displacement"],
        velocity=result["velocity"],
        acceleration=result["acceleration"],
        sample_rate=recording.sample_rate,
        estimator="observer",
        channels=tuple(role.value for role in recording.motion_roles),
        bias=result["bias"],
        settle_samples=min(design.settle_samples, recording.n_samples // 4),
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
    try:
        function = ESTIMATORS[estimator]
    except KeyError:
        raise InputError(
            f"unknown estimator '{estimator}'; choose from {', '.join(ESTIMATORS)}"
        ) from None
    return function(recording, **options)
