"""Validate an identified model on another record.

The states of the new record are estimated as in identification, then the model's
transmitted force F_T,model(x, x') and applied force M x'' + F_T,model are compared
with the measured ones:

    transmitted_force_relative_error = ||F_T - F_T,model|| / ||F_T||,  F_T = F - M x''
    force_relative_error             = ||F - (M x'' + F_T,model)|| / ||F||

on two sets of samples:

* identify's sample mask (:func:`forcestate.fit.problem.used_samples`, the samples an
  identification with the model's terms fits): past the estimator's transients and, when a
  term uses sign(x') (friction), without the samples of |x'| below the sign-velocity
  threshold (the model's ``options.sign_velocity_fraction``).  During a stick the friction
  force is whatever holds the joint, not f_f sign(x'), so an exact friction model misses
  it there; these are the headline errors;
* every sample past the estimator's transients (``all_samples``, sticks included).

Without a sign term the two sets are the same.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from forcestate.errors import InputError
from forcestate.estimation import States, estimate_states
from forcestate.estimation.result import estimation_document
from forcestate.fit.linear import DEFAULT_SIGN_VELOCITY_FRACTION, sample_mask
from forcestate.fit.problem import used_samples
from forcestate.forcemap import transmitted_force
from forcestate.model import IdentifiedModel
from forcestate.recording import Recording
from forcestate.terms import get_term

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
    "used",
)


def relative_error(measured, modelled) -> float:
    """||measured - modelled|| / ||measured|| (inf when ``measured`` is zero)."""
    measured = np.asarray(measured, dtype=float)
    norm = float(np.linalg.norm(measured))
    residual = float(np.linalg.norm(measured - np.asarray(modelled, dtype=float)))
    return residual / norm if norm > 0 else float("inf")


def _errors(measured_force, force_model, measured_ft, model_ft, mask) -> tuple:
    """(applied, transmitted relative error, RMS force residual [N]) on ``mask``; NaN on
    no sample."""
    if not mask.any():
        return float("nan"), float("nan"), float("nan")
    residual = measured_force[mask] - force_model[mask]
    return (
        relative_error(measured_force[mask], force_model[mask]),
        relative_error(measured_ft[mask], model_ft[mask]),
        float(np.sqrt(np.mean(residual**2))),
    )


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
        Samples past the estimator's transients: the ``*_all_samples`` errors.
    used : ndarray of bool, shape (n_samples,)
        Identify's sample mask on these states (:func:`forcestate.fit.problem.used_samples`):
        ``valid`` without the near-zero velocities when a term uses sign(x').
    sign_velocity_fraction : float or None
        The fraction of max |x'| below which ``used`` leaves samples out; None when no term
        uses sign(x') (``used`` equals ``valid``).
    force_relative_error : float
        ||F - F_model|| / ||F|| over the ``used`` samples (NaN when there are none).
    transmitted_force_relative_error : float
        ||F_T - F_T,model|| / ||F_T|| over the ``used`` samples.
    force_relative_error_all_samples : float
        ||F - F_model|| / ||F|| over the ``valid`` samples (sticks included).
    transmitted_force_relative_error_all_samples : float
        ||F_T - F_T,model|| / ||F_T|| over the ``valid`` samples.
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
    used: np.ndarray
    sign_velocity_fraction: float | None
    force_relative_error: float
    transmitted_force_relative_error: float
    force_relative_error_all_samples: float
    transmitted_force_relative_error_all_samples: float
    warnings: tuple[str, ...] = field(default_factory=tuple)

    def series(self) -> dict:
        """The time series of :data:`SERIES_COLUMNS` by name, shapes (n_samples,), SI
        (``valid`` and ``used`` as 0/1)."""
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
            self.used.astype(int),
        )
        return dict(zip(SERIES_COLUMNS, values, strict=True))

    def lowest_speed_used(self) -> float | None:
        """min |x'| over the ``used`` samples [m/s] when they leave near-zero velocities
        out (None without a sign term or a used sample)."""
        if self.sign_velocity_fraction is None or not self.used.any():
            return None
        return float(np.min(np.abs(self.states.velocity[self.used])))

    def _rms(self, mask) -> float:
        return _errors(
            self.recording.force,
            self.force_model,
            self.transmitted_force,
            self.transmitted_force_model,
            mask,
        )[2]

    def to_dict(self) -> dict:
        lowest = self.lowest_speed_used()
        return {
            "force_relative_error": self.force_relative_error,
            "transmitted_force_relative_error": self.transmitted_force_relative_error,
            "rms_force_residual": {"value": self._rms(self.used), "unit": "N"},
            "n_samples_used": int(self.used.sum()),
            "sample_mask": {
                "rule": "identify's (forcestate.fit.problem.used_samples)",
                "sign_velocity_fraction": self.sign_velocity_fraction,
                "lowest_speed_used": None if lowest is None else {"value": lowest, "unit": "m/s"},
                "n_samples_left_out": int(self.valid.sum() - self.used.sum()),
            },
            "all_samples": {
                "force_relative_error": self.force_relative_error_all_samples,
                "transmitted_force_relative_error": (
                    self.transmitted_force_relative_error_all_samples
                ),
                "rms_force_residual": {"value": self._rms(self.valid), "unit": "N"},
                "n_samples": int(self.valid.sum()),
            },
            "model": self.model.to_dict(),
            "estimation": estimation_document(self.states),
            "recording": self.recording.to_dict(),
            "warnings": list(self.warnings),
        }

    def summary(self) -> str:
        n_valid, n_used = int(self.valid.sum()), int(self.used.sum())
        head = (
            f"model ({', '.join(self.model.terms)}) on {self.recording.source}: "
            f"{n_valid} of {self.recording.n_samples} samples"
        )
        errors = (
            ("applied force relative error     ", self.force_relative_error,
             self.force_relative_error_all_samples),
            ("transmitted force relative error ", self.transmitted_force_relative_error,
             self.transmitted_force_relative_error_all_samples),
        )  # fmt: skip
        if self.sign_velocity_fraction is None:  # identify's mask is every valid sample
            lines = [head] + [f"{label} {masked:.4g}" for label, masked, _ in errors]
        else:
            lowest = self.lowest_speed_used()
            speed = "" if lowest is None else f"|x'| >= {lowest:.3g} m/s, "
            lines = [
                f"{head}; {n_used} in identify's sample mask ({speed}sign-velocity "
                f"fraction {self.sign_velocity_fraction:g})"
            ]
            lines += [
                f"{label} {masked:.4g} on identify's mask ({n_used} samples), "
                f"{everything:.4g} on all {n_valid} (sticks included)"
                for label, masked, everything in errors
            ]
        lines.append(f"states: {self.states.estimator} from {', '.join(self.states.channels)}")
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def recorded_sign_velocity_fraction(saved: dict, *, source=None) -> float:
    """The sign-velocity fraction an identification ran with: ``options.sign_velocity_fraction``
    of its JSON document ``saved`` (the default when absent or null).

    Raises
    ------
    InputError
        When it is not a number in [0, 1) (naming ``source``).
    """
    value = (saved.get("options") or {}).get("sign_velocity_fraction")
    if value is None:
        return DEFAULT_SIGN_VELOCITY_FRACTION
    number = value if isinstance(value, (int, float)) and not isinstance(value, bool) else None
    if number is None or not 0.0 <= number < 1.0:
        raise InputError(
            f"'options.sign_velocity_fraction' must be a number in [0, 1), got {value!r}",
            source=source,
        )
    return float(number)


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
    sign_velocity_fraction: float = DEFAULT_SIGN_VELOCITY_FRACTION,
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
    sign_velocity_fraction : float
        Identify's option of the same name (:func:`recorded_sign_velocity_fraction` reads it
        from the model's JSON): with a sign(x') term the headline errors leave out the
        samples identify would leave out at this fraction of max |x'|.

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
    if valid.any():
        used = used_samples(
            states, model.terms, sign_velocity_fraction=sign_velocity_fraction, auto=False
        )
    else:  # the transients cover the record: every sample, and identify's velocity rule
        valid = np.ones(recording.n_samples, dtype=bool)
        used = sample_mask(
            states.velocity,
            model.terms,
            sign_velocity_fraction=sign_velocity_fraction,
            velocity_std=states.velocity_std,
        )
    warnings = [*recording.warnings, *states.warnings]
    warnings += _range_warnings(states, valid, identified_ranges)
    if not used.any():
        warnings.append(
            "no sample passes identify's sample mask (every |x'| is below the sign-velocity "
            "threshold): the errors on it are undefined; see the all-samples errors"
        )
    signals = (recording.force, force_model, measured_ft, model_ft)
    masked, everything = _errors(*signals, used), _errors(*signals, valid)
    has_sign = any(get_term(name).uses_sign for name in model.terms)  # as sample_mask's
    return Reconstruction(
        model=model,
        recording=recording,
        states=states,
        transmitted_force=measured_ft,
        transmitted_force_model=model_ft,
        force_model=force_model,
        valid=valid,
        used=used,
        sign_velocity_fraction=float(sign_velocity_fraction) if has_sign else None,
        force_relative_error=masked[0],
        transmitted_force_relative_error=masked[1],
        force_relative_error_all_samples=everything[0],
        transmitted_force_relative_error_all_samples=everything[1],
        warnings=tuple(dict.fromkeys(warnings)),
    )
