"""The estimated full state of a joint: the result of every estimator."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from forcestate.estimation.observer import ObserverGains
    from forcestate.estimation.smoother_design import SmootherGains

_NOISE_UNITS = {"displacement": "m", "velocity": "m/s", "acceleration": "m/s^2"}


def _quantity(value, unit: str):
    return None if value is None else {"value": float(value), "unit": unit}


def estimation_block(states, mean_bias: float | None) -> dict:
    """The JSON ``estimation`` block of :class:`States` or of a streamed run's
    :class:`forcestate.identification.StateSummary` (the same attributes), with the mean
    accelerometer bias [m/s^2] (None without a bias state)."""
    return {
        "estimator": states.estimator,
        "channels": list(states.channels),
        "displacement_std": _quantity(states.displacement_std, "m"),
        "velocity_std": _quantity(states.velocity_std, "m/s"),
        "acceleration_std": _quantity(states.acceleration_std, "m/s^2"),
        "mean_bias": _quantity(mean_bias, "m/s^2"),
        "settle_samples": states.settle_samples,
        "noise": {
            name: {
                "value": float(value),
                "unit": _NOISE_UNITS.get(name, ""),
                "method": dict(states.noise_methods).get(name, "given"),
            }
            for name, value in states.noise_levels
        },
        "jerk_intensity": _quantity(states.jerk_intensity, "m^2/s^5"),
        "gain_restored": states.gain_restored,
        "warnings": list(states.warnings),
    }


def estimation_document(states) -> dict:
    """``states.to_dict()`` with the estimator's ``gains`` (its design's ``to_dict()``;
    None when it has none): the ``estimation`` block of identify's and reconstruct's JSON."""
    design = getattr(states, "design", None)
    to_dict = getattr(design, "to_dict", None)
    return {**states.to_dict(), "gains": None if to_dict is None else to_dict()}


# estimators whose estimate at a sample uses the samples after it: their end is a transient too
TWO_SIDED = ("smoother", "spectral")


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
    design : SmootherGains or None
        The designed smoother that produced the states (its frequency response gives the
        in-band gain restored by :mod:`forcestate.fit.consistency`); None otherwise.
    gain_restored : bool
        True once the in-band gain has been divided out (``identify`` then does not
        restore these states a second time when they are passed back to it).
    """

    displacement: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    sample_rate: float
    estimator: str
    channels: tuple[str, ...] = ()
    displacement_std: float | None = None
    velocity_std: float | None = None
    acceleration_std: float | None = None
    bias: np.ndarray | None = None
    settle_samples: int = 0
    warnings: tuple[str, ...] = field(default_factory=tuple)
    noise_levels: tuple[tuple[str, float], ...] = ()
    noise_methods: tuple[tuple[str, str], ...] = ()
    jerk_intensity: float | None = None
    design: SmootherGains | ObserverGains | None = field(default=None, repr=False, compare=False)
    gain_restored: bool = False

    @property
    def n_samples(self) -> int:
        return self.displacement.size

    @property
    def tail_samples(self) -> int:
        """Trailing samples of a two-sided estimator's end transient (``TWO_SIDED``), else 0."""
        return self.settle_samples if self.estimator in TWO_SIDED else 0

    def valid_mask(self) -> np.ndarray:
        """True for samples past the start-up transient and, for a two-sided estimator
        (smoother, spectral), before its end transient: the one rule of every user of the
        states (the fit's :func:`forcestate.fit.linear.sample_mask` starts from it)."""
        mask = np.ones(self.n_samples, dtype=bool)
        mask[: self.settle_samples] = False
        if self.tail_samples:
            mask[self.n_samples - self.tail_samples :] = False
        return mask

    def to_dict(self) -> dict:
        mean_bias = None if self.bias is None else float(np.mean(self.bias[self.settle_samples :]))
        return estimation_block(self, mean_bias)
