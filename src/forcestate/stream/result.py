"""The assembly of a streamed identification from the reduced sums.

:func:`finish` turns the pass reductions of :mod:`forcestate.stream` (observer or smoother)
into the one result class of every engine, :class:`forcestate.identification.Identification`
(parameters, fit statistics, the force-state map, the uncertainty and the error analysis),
with :class:`StreamStatistics` (the sums that pool records) attached.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from forcestate.errors import InputError
from forcestate.fit.diagnostics import (
    correlation_warnings,
    coverage_warnings,
    design_warnings,
    friction_warnings,
)
from forcestate.fit.linear import FitStatistics, condition_of, fit_linear, numerical_rank
from forcestate.fit.uncertainty import Uncertainty, batch_bounds, batch_means_from_sums
from forcestate.forcemap import ForceStateMap, grid_edges
from forcestate.identification import Identification, RecordSummary, StateSummary
from forcestate.model import IdentifiedModel, Parameter, passivity_warnings
from forcestate.planning import ErrorAnalysis, natural_frequency
from forcestate.stream.source import FitSums
from forcestate.terms import unit_of

if TYPE_CHECKING:  # the plan is made in stream.chunked, which imports this module
    from forcestate.stream.chunked import StreamPlan


def edges_of(plan: StreamPlan, sums: FitSums) -> tuple:
    """Edges of pass 3: the map grid spanning the used rows (as :func:`forcemap.grid_edges`)
    and, for a fit on samples, the batch bounds of the uncertainty [samples]
    (:func:`fit.uncertainty.batch_bounds`)."""
    if sums.n_used == 0:
        raise InputError("no usable samples for the force-state map")
    lo_hi = sums.extremes
    grid = grid_edges(lo_hi[0:2], lo_hi[2:4], plan.map_bins)
    if plan.fit_on != "samples":
        return grid
    return (*grid, batch_bounds(plan.n_samples, sums.n_used))


# ----------------------------------------------------------------------------- result
@dataclass(frozen=True)
class BatchSums:
    """Per-batch statistics of a streamed fit on samples (what pooling records needs).

    Attributes
    ----------
    scores : ndarray, shape (n_batches, n_terms)
        Score sums S_b = sum A_t r_t of each batch at the fitted coefficients.
    grams : ndarray, shape (n_batches, n_terms, n_terms)
        A^T A of each batch's used rows.
    coefficients : ndarray, shape (n_terms,)
        The coefficients the scores are taken at.
    """

    scores: np.ndarray
    grams: np.ndarray
    coefficients: np.ndarray

    def scores_at(self, coefficients) -> np.ndarray:
        """S_b at other coefficients c: S_b - G_b (c - fitted), shape (n_batches, n_terms)."""
        step = np.asarray(coefficients, float) - self.coefficients
        return self.scores - self.grams @ step


@dataclass(frozen=True)
class StreamStatistics:
    """What a streamed fit keeps to be pooled with other records.

    Attributes
    ----------
    fit_sums : FitSums
        The merged normal-equation sums of the used samples.
    batches : BatchSums or None
        The per-batch statistics behind the batch-means uncertainty (None on the map).
    """

    fit_sums: FitSums
    batches: BatchSums | None = None


@dataclass(frozen=True)
class PassOutputs:
    """What the passes over a record reduce to, whichever engine ran them.

    Attributes
    ----------
    vmax : float
        Largest |x'| of the estimated states [m/s] (pass 1).
    mean_bias : float
        Mean estimated accelerometer bias [m/s^2] (NaN without the bias state).
    sums : FitSums
        Merged normal-equation sums of the used samples (pass 2).
    coef : ndarray, shape (n_terms,)
        Coefficients of the pass-2 solve (SI).
    cells : ndarray, shape (n_cells, 3 + n_terms)
        Map cell sums: count, sum F_T, sum F_T^2, design column sums (pass 3).
    resid : ndarray, shape (n_batches, n_stats)
        Per-batch residual sums and scores (pass 3).
    mass_cells : ndarray, shape (n_cells, 5), or None
        With a fitted mass: per cell sum F, sum F^2, sum x'', sum x'' F, sum x''^2 [SI], from
        which the map of F - M x'' at the fitted M follows (``cells`` then holds the
        band-filtered fit rows); None with a given mass.
    """

    vmax: float
    mean_bias: float
    sums: FitSums
    coef: np.ndarray
    cells: np.ndarray
    resid: np.ndarray
    mass_cells: np.ndarray | None = None


def _stream_map(plan: StreamPlan, passes: PassOutputs, mass: float) -> ForceStateMap:
    """The force-state map from the pass-3 cell sums (count, sum F_T, sum F_T^2), or with a
    fitted mass ``mass`` [kg] that of F_T = F - M x'' from the per-cell sums of F and x''."""
    edges = edges_of(plan, passes.sums)
    nx, nv = plan.map_bins
    cells = passes.cells
    count = np.rint(cells[:, 0]).astype(np.int64)
    total, squares = cells[:, 1], cells[:, 2]
    if passes.mass_cells is not None:
        f, ff, a, af, aa = passes.mass_cells.T
        total, squares = f - mass * a, ff - 2.0 * mass * af + mass * mass * aa
    return ForceStateMap(
        edges[0],
        edges[1],
        count.reshape(nx, nv),
        total.reshape(nx, nv),
        squares.reshape(nx, nv),
        plan.map_min_count,
    )


def _map_rows(plan: StreamPlan, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """(design, target, holes) of a fit on the map from the pass-3 cell sums: each cell of
    at least ``map_min_count`` samples gives the means of its design columns and of F_T
    [N], as :func:`forcestate.fit.linear.map_design` in memory."""
    count = np.rint(cells[:, 0]).astype(np.int64)
    used = count >= plan.map_min_count
    design = cells[used, 3:] / count[used, None]
    target = cells[used, 1] / count[used]
    return design, target, int((~used).sum())


def _solved(plan: StreamPlan, passes: PassOutputs) -> tuple[np.ndarray, FitStatistics, int]:
    """(coefficients, fit statistics, rank): the pass-2 solve refined by the pass-3 sums on
    samples, or the fit of the map's cell means.  The rank is the in-memory rule
    (:func:`forcestate.fit.linear.numerical_rank`) on the merged Gram's singular values,
    which resolve only to about sqrt(eps) of the largest: whatever the chunking, an exactly
    collinear design is rank deficient (an eps-level tolerance counted the Gram's rounding
    as a singular value in some chunkings and not in others)."""
    sums, coef, cells = passes.sums, passes.coef, passes.cells
    p = len(plan.labels)
    total = np.atleast_2d(passes.resid).sum(axis=0)
    rr, ss_tot, yy, a_r = total[0], total[1], total[2], total[3 : 3 + p]
    delta, singular = sums.solve(correction=a_r)
    rr = max(rr - 2.0 * delta @ a_r + delta @ sums.gram @ delta, 0.0)
    n_used = sums.n_used
    rank = numerical_rank(singular)
    if plan.fit_on != "samples":
        design, target, n_holes = _map_rows(plan, cells)
        fitted = fit_linear(design, target, plan.labels, n_excluded=n_holes, on="map")
        return fitted.coefficients, fitted.statistics, fitted.rank
    rms = float(np.sqrt(rr / n_used))
    rms_target = float(np.sqrt(yy / n_used))
    stats = FitStatistics(
        rms,
        float(1.0 - rr / ss_tot) if ss_tot > 0 else float("nan"),
        rms / rms_target if rms_target > 0 else float("nan"),
        n_used,
        plan.n_samples - n_used,
        condition_of(singular, rank),
        "samples",
    )
    return coef + delta, stats, rank


def _stream_errors(
    plan: StreamPlan, passes: PassOutputs, coefficients: np.ndarray
) -> tuple[Uncertainty | None, BatchSums | None]:
    """Batch-means uncertainty from the per-batch sums (fits on samples with batch Grams), or
    the in-memory map fit's sandwich on the cell means (:func:`_map_errors`)."""
    if plan.fit_on != "samples":
        return _map_errors(plan, passes.cells, coefficients), None
    batches = np.atleast_2d(passes.resid)
    p = len(plan.labels)
    if batches.shape[1] != 3 + p + p * p:
        return None, None
    batch_sums = _batch_sums(plan, batches, passes.coef, coefficients)
    errors = batch_means_from_sums(
        passes.sums.gram,
        batch_sums.scores,
        coefficients,
        plan.labels,
        n_used=passes.sums.n_used,
        n_total=plan.n_samples,
    )
    return errors, batch_sums


def _map_errors(plan: StreamPlan, cells: np.ndarray, coefficients: np.ndarray) -> Uncertainty:
    """Covariance of a fit on the map: :func:`forcestate.fit.problem.parameter_errors` with
    ``on="map"`` (HAC with bandwidth 0, the plain sandwich over the cells) on the cell-mean
    design and residual, as the in-memory fit on the map."""
    from forcestate.fit.problem import parameter_errors

    design, target, _ = _map_rows(plan, cells)
    residual = target - design @ coefficients
    used = np.ones(residual.size, dtype=bool)  # every row of a map fit (unused there)
    return parameter_errors(
        design, residual, coefficients, plan.labels, used, on="map", covariance="hac"
    )


def _stream_model(
    plan: StreamPlan, coefficients: np.ndarray, errors: Uncertainty | None
) -> IdentifiedModel:
    """The identified model: the coefficients with their intervals, the given shape values."""

    def param(name, value):
        if errors is None:
            return Parameter(name, float(value), unit_of(name))
        se, ci = errors.of(name)
        return Parameter(name, float(value), unit_of(name), se, ci)

    values = dict(zip(plan.labels, coefficients, strict=True))
    parameters = {name: param(name, values[name]) for name in plan.names}
    for name, value in plan.shape.items():
        parameters[name] = Parameter(name, float(value), unit_of(name), fixed=True)
    mass = Parameter("mass", plan.mass, "kg", fixed=True)
    if plan.fit_mass:
        mass = param("mass", values["mass"])
    return IdentifiedModel(mass, parameters, plan.names)


def _stream_analysis(
    plan: StreamPlan, sums: FitSums, model: IdentifiedModel
) -> ErrorAnalysis | None:
    """The error analysis (None without applied force); as in memory, the mass
    sensitivity of the coefficients only for a fit on samples."""
    p = len(plan.labels)
    if not sums.inertia[p + 1] > 0:
        return None
    if plan.fit_mass:
        return _fitted_mass_analysis(sums, model)
    sensitivity = {}
    if plan.fit_on == "samples":
        values = sums.mass_sensitivity(plan.mass) if plan.mass > 0 else np.zeros(p)
        sensitivity = dict(zip(plan.names, (float(v) for v in values), strict=True))
    k1 = model.parameters["k1"].value if "k1" in model.parameters else None
    return ErrorAnalysis(
        float(plan.mass_uncertainty),
        sensitivity,
        sums.inertial_force_ratio(),
        natural_frequency(k1, plan.mass),
        sums.motion_frequency(),
        float(plan.mass),
    )


def _fitted_mass_analysis(sums: FitSums, model: IdentifiedModel) -> ErrorAnalysis:
    """The error analysis of a fitted mass, as in memory: no mass uncertainty to propagate,
    the inertial force ratio |M| RMS(x'') / RMS(F) at the fitted M (the sums of a fitted
    mass hold sum x''^2 where a given mass's hold sum (M x'')^2)."""
    mass = model.mass.value
    k1 = model.parameters["k1"].value if "k1" in model.parameters else None
    return ErrorAnalysis(
        None,
        {},
        abs(mass) * sums.inertial_force_ratio(),
        natural_frequency(k1, mass),
        sums.motion_frequency(),
        float(mass),
    )


def _stream_options(plan: StreamPlan, *, n_chunks: int, chunk_size: int, engine: str) -> dict:
    """The options the streamed identification ran with (the JSON ``options``; the keys the
    stream has no choice of at the values it runs with)."""
    return {
        "terms": list(plan.names),
        "estimator": plan.estimator,
        "fit_on": plan.fit_on,
        "fit_mass": plan.fit_mass,
        "map_bins": list(plan.map_bins),
        "map_min_count": plan.map_min_count,
        "sign_velocity_fraction": plan.sign_velocity_fraction,
        "shape": dict(plan.shape),
        "mass_uncertainty": plan.mass_uncertainty,
        "covariance": "batch-means",
        "restore_gain": plan.restore_gain,  # as asked (an observer has no gain to restore)
        "band_gain": None if plan.band_gain is None else plan.band_gain.to_dict(),
        "objective": "equation",
        # the observer's design frequency [Hz] (an observer option; null for the smoother)
        "test_frequency": plan.test_frequency if plan.estimator == "observer" else None,
        "chunk_size": int(chunk_size),
        "n_chunks": int(n_chunks),
        "engine": engine,
    }


def _record(plan: StreamPlan) -> RecordSummary:
    """The plan's record description (a bare one for a plan made without it)."""
    if plan.record is not None:
        return plan.record
    return RecordSummary(plan.source, plan.sample_rate, plan.n_samples)


def _estimator_warnings(plan: StreamPlan, sums: FitSums) -> tuple[str, ...]:
    """The estimator's warnings: the plan's, and for the observer the damping bias its
    shared noise causes (:func:`forcestate.estimation.observer_noise.moment_warnings` on the
    merged moments of the settled samples), as the in-memory observer's states carry."""
    if plan.estimator != "observer":
        return tuple(plan.warnings)
    from forcestate.estimation.observer_noise import moment_warnings

    bias = moment_warnings(plan.gains, dict(plan.noise_levels), sums.moments)
    return (*plan.warnings, *bias)


def _state_summary(plan: StreamPlan, mean_bias: float, warnings: tuple) -> StateSummary:
    """The estimator's description (:class:`StateSummary`) from the plan's design, with
    the estimator's ``warnings``."""
    design = plan.gains
    roles = [str(channel["role"]) for channel in _record(plan).channels]
    motion = tuple(role for role in roles if role != "force")  # as the in-memory States
    common = {
        "estimator": plan.estimator,
        "channels": motion or tuple(plan.channels),
        "sample_rate": plan.sample_rate,
        "settle_samples": plan.settle_samples,
        "mean_bias": float(mean_bias) if np.isfinite(mean_bias) else None,
        "design": design,
        "warnings": tuple(warnings),
        "gain_restored": plan.band_gain is not None,
    }
    if plan.estimator != "smoother":
        return StateSummary(**common)
    std = design.std
    return StateSummary(
        **common,
        displacement_std=std["displacement"],
        velocity_std=std["velocity"],
        acceleration_std=std["acceleration"],
        noise_levels=tuple(zip(design.channels, design.noise_std, strict=True)),
        noise_methods=tuple(
            (name, dict(design.noise_methods).get(name, "given")) for name in design.channels
        ),
        jerk_intensity=design.jerk_intensity,
    )


def _coverage(
    plan: StreamPlan, sums: FitSums, stats: FitStatistics, fmap: ForceStateMap
) -> list[str]:
    """:func:`forcestate.fit.diagnostics.coverage_warnings` from the merged sums, as the
    in-memory :func:`forcestate.fit.problem.fit_coverage`: the fit's rows for its fitted
    quantities (the stream's shape parameters are given), the used samples of the
    valid ones (past the start-up transient and, for the smoother, before the end one)
    with a friction floor, the map's cells."""
    tail = plan.settle_samples if plan.estimator == "smoother" else 0
    return coverage_warnings(
        stats.n_used,
        len(plan.labels),
        on=stats.on,
        n_used=sums.n_used,
        n_valid=max(plan.n_samples - plan.settle_samples - tail, 0),
        sign_fraction=plan.sign_fraction,
        fmap=fmap if stats.on == "map" else None,
    )


def finish(
    plan: StreamPlan, passes: PassOutputs, *, n_chunks: int, engine: str, chunk_size=None
) -> Identification:
    """Assemble the result from the reduced pass outputs.

    Parameters
    ----------
    plan : StreamPlan
        The identification plan.
    passes : PassOutputs
        The merged outputs of the passes.
    n_chunks : int
        Chunks (or spans) the record was read in.
    engine : str
        ``"chunked"``, ``"threads"`` or ``"dask"`` (reported in the options).
    chunk_size : int, optional
        Samples of the longest piece (default: the plan's chunk length).
    """
    coefficients, stats, rank = _solved(plan, passes)
    errors, batch_sums = _stream_errors(plan, passes, coefficients)
    model = _stream_model(plan, coefficients, errors)
    fmap = _stream_map(plan, passes, model.mass.value)
    analysis = _stream_analysis(plan, passes.sums, model)
    record = _record(plan)
    # in the in-memory order: data, estimator, design, friction, correlations, error
    # analysis, then the negative coefficients of a passive joint
    estimator = _estimator_warnings(plan, passes.sums)
    warnings = [*record.warnings, *estimator]
    warnings += design_warnings(rank, stats.condition_number, len(plan.labels))
    warnings += friction_warnings(plan.names, passes.sums.velocity_reversals)
    warnings += correlation_warnings(errors)
    warnings += _coverage(plan, passes.sums, stats, fmap)
    if analysis is not None:
        warnings += analysis.warnings()
    warnings += passivity_warnings(model)
    size = plan.chunks[0][1] - plan.chunks[0][0] if chunk_size is None else chunk_size
    return Identification(
        model=model,
        fit=stats,
        states=_state_summary(plan, passes.mean_bias, estimator),
        transmitted_force=None,
        force_map=fmap,
        used=None,
        recording=record,
        options=_stream_options(plan, n_chunks=n_chunks, chunk_size=size, engine=engine),
        warnings=tuple(warnings),
        uncertainty=errors,
        analysis=analysis,
        statistics=StreamStatistics(passes.sums, batch_sums),
    )


def _batch_sums(plan: StreamPlan, batches, first, coefficients) -> BatchSums:
    """Batch statistics at the final coefficients.

    Pass 3 summed A^T r per batch at the first solution ``first``; moving to the refined
    ``coefficients`` changes each batch's score sum by -G_b (coefficients - first), with
    G_b the batch's A^T A (its lower triangle from pass 3).
    """
    p = len(plan.labels)
    lower = np.tril(batches[:, 3 + p :].reshape(-1, p, p))
    grams = lower + np.transpose(np.tril(lower, -1), (0, 2, 1))
    at_first = BatchSums(batches[:, 3 : 3 + p], grams, np.asarray(first, float))
    scores = at_first.scores_at(coefficients)
    return BatchSums(scores, grams, np.asarray(coefficients, float))
