"""Validate an identified model on another record.

The states of the new record are estimated as in identification, then the model's
transmitted force F_T,model(x, x') and applied force M x'' + F_T,model are compared
with the measured ones:

    transmitted_force_relative_error = ||F_T - F_T,model|| / ||F_T||,  F_T = F - M x''
    force_relative_error             = ||F - (M x'' + F_T,model)|| / ||F||

over the samples past the estimator's start-up transient.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from forcestate.estimation import States, estimate_states
from forcestate.estimation.result import estimation_document
from forcestate.forcemap import transmitted_force
from forcestate.model import IdentifiedModel
from forcestate.recording import Recording

SERIES_COLUMNS = (
    "time",
    "force",
    "force_model",
    "transmitted_force",
    "transmitted_force_model",
    "displacement_estimated",
    "velocity_estimated",
    "acceleration_estimated",
    "valid",
)


def relative_error(measured, modelled) -> float:
    """||measured - modelled|| / ||measured|| (inf when ``measured`` is zero)."""
    measured = np.asarray(measured, dtype=float)
    norm = float(np.linalg.norm(measured))
    residual = float(np.linalg.norm(measured - np.asarray(modelled, dtype=float)))
    return residual / norm if norm > 0 else float("inf")


@dataclass(frozen=True)
class Reconstruction:
    """A model applied to a record.

    Attributes
    ----------
    model : IdentifiedModel
        The model applied.
    recording : Recording
        The record it was applied to.
    states : States
        States estimated from the record.
    transmitted_force : ndarray, shape (n_samples,)
        Measured F_T = F - M x'' [N] (x'' estimated).
    transmitted_force_model : ndarray, shape (n_samples,)
        The model's F_T(x, x') on the estimated states [N].
    force_model : ndarray, shape (n_samples,)
        The model's applied force M x'' + F_T,model [N].
    valid : ndarray of bool, shape (n_samples,)
        Samples past the estimator's transient, used in the errors.
    force_relative_error : float
        ||F - F_model|| / ||F|| over the valid samples.
    transmitted_force_relative_error : float
        ||F_T - F_T,model|| / ||F_T|| over the valid samples.
    warnings : tuple of str
        From the data and the estimator, and any extrapolation beyond the model's data.
    """

    model: IdentifiedModel
    recording: Recording
    states: States
    transmitted_force: np.ndarray
    transmitted_force_model: np.ndarray
    force_model: np.ndarray
    valid: np.ndarray
    force_relative_error: float
    transmitted_force_relative_error: float
    warnings: tuple[str, ...] = field(default_factory=tuple)

    def series(self) -> dict:
        """The time series of :data:`SERIES_COLUMNS` by name, shapes (n_samples,), SI."""
        values = (
            self.recording.time,
            self.recording.force,
            self.force_model,
            self.transmitted_force,
            self.transmitted_force_model,
            self.states.displacement,
            self.states.velocity,
            self.states.acceleration,
            self.valid.astype(int),
        )
        return dict(zip(SERIES_COLUMNS, values, strict=True))

    def to_dict(self) -> dict:
        residual = self.recording.force - self.force_model
        return {
            "force_relative_error": self.force_relative_error,
            "transmitted_force_relative_error": self.transmitted_force_relative_error,
            "rms_force_residual": {
                "value": float(np.sqrt(np.mean(residual[self.valid] ** 2))),
                "unit": "N",
            },
            "n_samples_used": int(self.valid.sum()),
            "model": self.model.to_dict(),
            "estimation": estimation_document(self.states),
            "recording": self.recording.to_dict(),
            "warnings": list(self.warnings),
        }

    def summary(self) -> str:
        lines = [
            f"model ({', '.join(self.model.terms)}) on {self.recording.source}: "
            f"{int(self.valid.sum())} of {self.recording.n_samples} samples",
            f"applied force relative error      {self.force_relative_error:.4g}",
            f"transmitted force relative error  {self.transmitted_force_relative_error:.4g}",
            f"states: {self.states.estimator} from {', '.join(self.states.channels)}",
        ]
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def _range_warnings(states: States, valid: np.ndarray, ranges: dict | None) -> list:
    warnings = []
    for key, values, unit in (
        ("displacement_range", states.displacement[valid], "m"),
        ("velocity_range", states.velocity[valid], "m/s"),
    ):
        span = (ranges or {}).get(key)
        if not span or values.size == 0:
            continue
        low, high = (span.get("value", span) if isinstance(span, dict) else span)[:2]
        width = high - low
        outside = (values < low - 0.05 * width) | (values > high + 0.05 * width)
        if outside.any():
            warnings.append(
                f"{100 * outside.mean():.1f} % of the samples lie outside the identification's "
                f"{key.split('_')[0]} range [{low:.3g}, {high:.3g}] {unit}; the model extrapolates"
            )
    return warnings


def reconstruct(
    model: IdentifiedModel,
    recording: Recording,
    *,
    estimator: str = "observer",
    estimator_options: dict | None = None,
    states: States | None = None,
    identified_ranges: dict | None = None,
) -> Reconstruction:
    """Apply an identified model to a record and measure how well it predicts the forces.

    Parameters
    ----------
    model : IdentifiedModel
        E.g. ``IdentifiedModel.from_dict(json.load(...))``.
    recording : Recording
        Another test of the same joint.
    estimator : str
        State estimator (see :func:`forcestate.estimation.estimate_states`).
    estimator_options : dict, optional
        Passed to the estimator.
    states : States, optional
        Already estimated states (skips estimation).
    identified_ranges : dict, optional
        ``{"displacement_range": [lo, hi], "velocity_range": [lo, hi]}`` [m], [m/s] of the
        identification (the ``"map"`` entry of its JSON); samples beyond give a warning.

    Returns
    -------
    Reconstruction
    """
    if states is None:
        states = estimate_states(recording, estimator, **(estimator_options or {}))
    mass = model.mass.value
    measured_ft = transmitted_force(recording.force, states.acceleration, mass)
    model_ft = model.transmitted_force(states.displacement, states.velocity, states.sample_rate)
    force_model = mass * states.acceleration + model_ft
    valid = states.valid_mask()
    if not valid.any():
        valid = np.ones(recording.n_samples, dtype=bool)
    warnings = [*recording.warnings, *states.warnings]
    warnings += _range_warnings(states, valid, identified_ranges)
    return Reconstruction(
        model=model,
        recording=recording,
        states=states,
        transmitted_force=measured_ft,
        transmitted_force_model=model_ft,
        force_model=force_model,
        valid=valid,
        force_relative_error=relative_error(recording.force[valid], force_model[valid]),
        transmitted_force_relative_error=relative_error(measured_ft[valid], model_ft[valid]),
        warnings=tuple(dict.fromkeys(warnings)),
    )
