"""One model fitted jointly over several records of the same joint.

Each record keeps its own states (estimated, and gain-restored, record by record;
a memory state q' + p q = x' integrated within its own record from rest); the
design rows and the transmitted force of every record are stacked and one set of
coefficients, shape parameters and (optionally) one mass is fitted to all of them.
With ``terms="auto"`` the selection of :mod:`forcestate.fit.selection` runs on the
stacked rows, its halves taken within each record, and the memory terms (kappa,
p) are candidates: tests at several frequencies separate a memory state from rate
dependence (at one frequency kappa q imitates a spring and a damper together).
Intervals are batch means over the records end to end.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from forcestate.errors import InputError
from forcestate.estimation import States, estimate_states
from forcestate.fit.consistency import band_gain, restore_states
from forcestate.fit.linear import AUTO_GUARD_SAMPLES, FitStatistics, fit_linear
from forcestate.fit.problem import fitted_parameter, jacobian, used_samples
from forcestate.fit.selection import DEFAULT_LIBRARY, MEMORY_LIBRARY, Selection, select_terms
from forcestate.fit.separable import ShapeRange, default_shape_range, fit_separable
from forcestate.fit.uncertainty import Uncertainty, batch_means_uncertainty
from forcestate.forcemap import force_state_map, transmitted_force
from forcestate.identification import Identification
from forcestate.model import (
    IdentifiedModel,
    Parameter,
    checked_shapes,
    passivity_warnings,
    without_passivity_warnings,
)
from forcestate.pipeline import identify
from forcestate.terms import StateData, design_matrix, parse_terms, shape_names
from forcestate.version import __version__

JOINT_LIBRARY = (*DEFAULT_LIBRARY, *MEMORY_LIBRARY)
MAP_MIN_COUNT = 3  # cells of a record's map with fewer samples are holes (as identify's)


@dataclass(frozen=True)
class JointIdentification:
    """A model identified jointly from several records.

    Attributes
    ----------
    model : IdentifiedModel
        The one model (mass, coefficients, shape values with intervals).
    fit : FitStatistics
        Goodness of fit over every record's rows.
    records : tuple of Identification
        Per record: its states, map and the joint model's fit on it (``model`` is
        the joint model; ``fit`` its statistics on that record).
    uncertainty : Uncertainty or None
        Batch-means covariance over the records end to end.
    selection : Selection or None
        The term selection, with ``terms="auto"``.
    options : dict
        Options of the run.
    warnings : tuple of str
        Warnings of the records and of the joint fit (the joint model's negative
        coefficients, :func:`forcestate.model.passivity_warnings`; not the records' own).
    """

    model: IdentifiedModel
    fit: FitStatistics
    records: tuple[Identification, ...]
    uncertainty: Uncertainty | None
    selection: Selection | None
    options: dict[str, object]
    warnings: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        out = {
            "forcestate_version": __version__,
            **self.model.to_dict(),
            "fit": self.fit.to_dict(),
            "records": [
                {
                    "source": r.recording.source,
                    "recording": r.recording.to_dict(),
                    "estimation": r.states.to_dict(),
                    "fit": r.fit.to_dict(),
                    "map": r.force_map.to_dict(),
                    "warnings": list(r.warnings),
                }
                for r in self.records
            ],
            "options": dict(self.options),
            "warnings": list(self.warnings),
            # present when not computed, as in an Identification's document
            "uncertainty": None if self.uncertainty is None else self.uncertainty.to_dict(),
            "selection": None if self.selection is None else self.selection.to_dict(),
        }
        return out

    def summary(self) -> str:
        lines = [f"joint fit of {len(self.records)} records: {', '.join(self.model.terms)}"]
        lines += self.model.table_lines()
        f = self.fit
        lines.append(
            f"fit on {f.n_used} samples of every record: RMS residual {f.rms_residual:.4g} N, "
            f"R^2 {f.r2:.6f}, normalised residual {f.normalised_residual:.3g}"
        )
        for r in self.records:
            lines.append(
                f"  {r.recording.source}: {r.fit.n_used} samples at {r.recording.sample_rate:g} "
                f"Hz, normalised residual {r.fit.normalised_residual:.3g}"
            )
        if self.selection is not None:
            lines.append(self.selection.summary())
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def _statistics(residual, target, n_excluded, condition):
    rss = float(residual @ residual)
    centred = target - target.mean()
    rms_target = float(np.sqrt(np.mean(target**2)))
    rms = float(np.sqrt(rss / residual.size))
    return FitStatistics(
        rms,
        1.0 - rss / float(centred @ centred) if centred.any() else float("nan"),
        rms / rms_target if rms_target > 0 else float("nan"),
        int(residual.size),
        int(n_excluded),
        float(condition),
    )


def _states(recording, estimator, restore_gain):
    states = estimate_states(recording, estimator)
    if restore_gain and states.estimator == "smoother":
        gain = band_gain(recording, states)
        if gain is not None:
            states = restore_states(states, gain)
    return states


def _ranges(names, given, parts):
    """Search ranges of the free shape parameters, spanning every record."""
    out = {}
    for name in shape_names(names):
        if name in given:
            continue
        each = [
            default_shape_range(name, s.displacement[u], s.velocity[u], s.sample_rate)
            for s, u in parts
        ]
        lower = min(r.lower for r in each)
        upper = max(r.upper for r in each)
        grid = np.unique(np.concatenate([r.grid for r in each]))
        grid = grid[(grid > lower) & (grid < upper)]
        out[name] = ShapeRange(lower, upper, grid[:: max(grid.size // 24, 1)], each[0].log_scale)
    return out


def identify_joint(
    recordings,
    *,
    mass: float | None = None,
    fit_mass: bool = False,
    terms="auto",
    shape: dict | None = None,
    estimator: str = "smoother",
    sign_velocity_fraction: float = 0.05,
    mass_uncertainty: float = 0.02,
    library=JOINT_LIBRARY,
    restore_gain: bool = True,
    map_bins=(25, 25),
) -> JointIdentification:
    """Identify one model from several records of the same joint.

    Parameters
    ----------
    recordings : sequence of Recording
        Two or more records (each with force and motion channels).
    mass : float, optional
        Effective mass M [kg]; required unless ``fit_mass``.
    fit_mass : bool
        Fit one M [kg] to every record.
    terms : str or sequence of str
        Term names, or ``"auto"`` (memory terms are candidates).
    shape : dict, optional
        Fixed shape parameters.
    estimator : str
        State estimator of every record.
    sign_velocity_fraction : float
        Samples with |x'| below this fraction of max |x'| are left out when a friction
        term is a candidate or given, with the sample either side of each (the guard of
        the term selection, whatever the terms): in the joint fit and in every record's
        statistics and map alike.
    mass_uncertainty : float
        Stated relative uncertainty of a fixed mass (the selection's mass test).
    library : sequence of str
        Candidates of ``terms="auto"``.
    restore_gain : bool
        Restore each record's smoother gain (see ``identify``).
    map_bins : int or (int, int)
        Grid of each record's force-state map.

    Returns
    -------
    JointIdentification
    """
    recordings = list(recordings)
    if len(recordings) < 2:
        raise InputError("a joint fit needs at least two records")
    if fit_mass == (mass is not None):
        raise InputError("give either a fixed mass or fit_mass, not both (nor neither)")
    auto = isinstance(terms, str) and terms.strip() == "auto"
    names = parse_terms(library if auto else terms)
    shape = checked_shapes(shape, names)
    fixed_mass = 0.0 if fit_mass else float(mass)
    rows = _stacked_rows(
        recordings, names, estimator, restore_gain, sign_velocity_fraction, fixed_mass, shape
    )
    selection = None
    if auto:
        selection = _joint_selection(rows, names, shape, fit_mass, mass_uncertainty * fixed_mass)
        names = selection.terms
    model, fit, errors, shape, free = _joint_fit(rows, names, shape, fit_mass, fixed_mass)
    records = tuple(
        _record_view(rec, states, used, model, shape, map_bins, sign_velocity_fraction)
        for rec, (states, used) in zip(recordings, rows.parts, strict=True)
    )
    warnings = [f"{r.recording.source}: {w}" for r in records for w in r.warnings]
    warnings += passivity_warnings(model)  # of the joint model, once (not per record)
    options = {
        "terms": "auto" if auto else list(names),
        "estimator": estimator,
        "fit_mass": bool(fit_mass),
        "shape": {k: v for k, v in shape.items() if k not in free},
        "sign_velocity_fraction": float(sign_velocity_fraction),
        # every record's rows: the selection's mask (its wider guard) whatever the terms
        "sign_velocity_guard_samples": AUTO_GUARD_SAMPLES,
        "map_bins": list(np.broadcast_to(map_bins, (2,)).tolist()),
        "map_min_count": MAP_MIN_COUNT,
        "mass_uncertainty": mass_uncertainty,
        "covariance": "batch-means",
        "restore_gain": bool(restore_gain),
        "records": len(recordings),
    }
    return JointIdentification(model, fit, records, errors, selection, options, tuple(warnings))


@dataclass(frozen=True)
class _StackedRows:
    """Every record's fitted rows, end to end.

    Attributes
    ----------
    parts : tuple of (States, ndarray of bool)
        Per record: its states and the samples it fits.
    target : ndarray, shape (n_rows,)
        F - M x'' [N] with the given mass (F with a fitted one).
    acceleration : ndarray, shape (n_rows,)
        The estimated x'' [m/s^2] of the rows.
    position : ndarray of int, shape (n_rows,)
        Each row's sample index in the records end to end.
    group : ndarray of int, shape (n_rows,)
        Each row's record.
    n_total : int
        Samples of all records.
    given : dict of str to float
        The shape values given (fixed) [SI].
    """

    parts: tuple[tuple[States, np.ndarray], ...]
    target: np.ndarray
    acceleration: np.ndarray
    position: np.ndarray
    group: np.ndarray
    n_total: int
    given: dict[str, float]

    def design(self, term_names, values) -> np.ndarray:
        """The stacked design rows of ``term_names`` at the shape ``values`` (given ones win)."""
        values = {**values, **self.given}
        return np.vstack(
            [
                design_matrix(
                    term_names, StateData(s.displacement, s.velocity, s.sample_rate), values
                )[u]
                for s, u in self.parts
            ]
        )


def _stacked_rows(
    recordings, names, estimator, restore_gain, sign_velocity_fraction, fixed_mass, shape
) -> _StackedRows:
    """Each record's states (gain-restored) and fitted rows, stacked."""
    parts, targets, accelerations, positions, groups = [], [], [], [], []
    offset = 0
    for k, recording in enumerate(recordings):
        states = _states(recording, estimator, restore_gain)
        # the selection's wide guard whatever the terms (as before this step was shared)
        used = used_samples(states, names, sign_velocity_fraction=sign_velocity_fraction, auto=True)
        parts.append((states, used))
        targets.append(transmitted_force(recording.force, states.acceleration, fixed_mass)[used])
        accelerations.append(states.acceleration[used])
        positions.append(offset + np.flatnonzero(used))
        groups.append(np.full(int(used.sum()), k))
        offset += recording.n_samples
    return _StackedRows(
        tuple(parts),
        np.concatenate(targets),
        np.concatenate(accelerations),
        np.concatenate(positions),
        np.concatenate(groups),
        offset,
        dict(shape),
    )


def _joint_selection(rows: _StackedRows, names, shape, fit_mass: bool, mass_error: float):
    """The terms chosen over the stacked rows (memory terms are candidates); ``mass_error``
    is the stated uncertainty of a fixed mass [kg]."""
    selection = select_terms(
        rows.design,
        rows.target,
        _ranges(names, shape, rows.parts),
        library=names,
        extra_column=rows.acceleration if fit_mass else None,
        row_index=rows.position,
        row_group=rows.group,
        mass_force=None if fit_mass else mass_error * rows.acceleration,
        allow_memory=True,
    )
    if not selection.terms:
        raise InputError("term selection found no term that explains the force")
    return selection


def _joint_fit(rows: _StackedRows, names, shape, fit_mass: bool, fixed_mass: float):
    """(model, fit statistics, batch-means uncertainty, shape values, free shapes) of the
    one model fitted to the stacked rows."""
    labels = (*names, *(("mass",) if fit_mass else ()))
    ranges = _ranges(names, shape, rows.parts)
    target, acceleration = rows.target, rows.acceleration

    def build_rows(values):
        columns = rows.design(names, values)
        return np.column_stack([columns, acceleration]) if fit_mass else columns

    if ranges:
        separable = fit_separable(build_rows, target, labels, ranges, fixed_shape=shape)
        shape, linear = dict(separable.shape), separable.linear
    else:
        linear = fit_linear(build_rows(shape), target, labels)
    coefficients = np.asarray(linear.coefficients, float)
    free = tuple(ranges)
    design_jacobian = jacobian(build_rows, shape, free, coefficients, build_rows(shape))
    residual = target - build_rows(shape) @ coefficients
    values = np.array([*coefficients, *(shape[k] for k in free)])
    errors = batch_means_uncertainty(
        design_jacobian,
        residual,
        values,
        (*labels, *free),
        sample_index=rows.position,
        n_total=rows.n_total,
    )
    model = _model(labels, coefficients, shape, free, errors, fit_mass, fixed_mass, names)
    force_t = target + (fixed_mass - model.mass.value) * acceleration
    n_excluded = rows.n_total - residual.size  # every record's samples the fit left out
    fit = _statistics(residual, force_t, n_excluded, linear.statistics.condition_number)
    return model, fit, errors, shape, free


def _model(labels, coefficients, shape, free, errors, fit_mass, fixed_mass, names):
    values = dict(zip(labels, coefficients, strict=True))
    parameters = {name: fitted_parameter(name, values[name], errors) for name in names}
    for name, value in shape.items():
        parameters[name] = fitted_parameter(name, value, errors, fixed=name not in free)
    mass = (
        fitted_parameter("mass", values["mass"], errors)
        if fit_mass
        else Parameter("mass", fixed_mass, "kg", fixed=True)
    )
    return IdentifiedModel(mass, parameters, tuple(names))


def _record_view(
    recording, states, used, model, shape, map_bins, sign_velocity_fraction
) -> Identification:
    """One record's Identification carrying the joint model and its fit on this record.

    Its fit statistics and force-state map are those of the samples the joint fit used of
    this record (``used``: the joint fit's sign-velocity floor and guard), so the records'
    sample counts add up to the joint fit's; the condition number is that of the joint
    terms' design on those samples.
    """
    single = identify(
        recording,
        mass=model.mass.value,
        terms=list(model.terms),
        shape=shape,
        states=states,
        restore_gain=False,
        uncertainty=False,
        map_bins=map_bins,
        map_min_count=MAP_MIN_COUNT,
        sign_velocity_fraction=sign_velocity_fraction,
    )
    data = StateData(states.displacement, states.velocity, states.sample_rate)
    force_t = transmitted_force(recording.force, states.acceleration, model.mass.value)
    predicted = model.transmitted_force(states.displacement, states.velocity, states.sample_rate)
    residual = (force_t - predicted)[used]
    design = design_matrix(model.terms, data, shape)[used]
    condition = fit_linear(design, force_t[used], model.terms).statistics.condition_number
    fit = _statistics(residual, force_t[used], int(used.size - used.sum()), condition)
    force_map = force_state_map(
        states.displacement,
        states.velocity,
        force_t,
        bins=map_bins,
        min_count=MAP_MIN_COUNT,
        mask=used,
    )
    # the record's own fit's negative coefficients are not the joint model's (those are
    # the joint result's warnings)
    warnings = without_passivity_warnings(single.warnings, single.model)
    return replace(
        single,
        model=model,
        fit=fit,
        transmitted_force=force_t,
        force_map=force_map,
        used=used,
        warnings=warnings,
    )
