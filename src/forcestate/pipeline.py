"""The force-state mapping pipeline in one call, like pvlib's ``ModelChain``.

recording -> estimate_states -> transmitted_force -> force_state_map -> fit -> Identification

The fit step solves F = M x'' + sum_j c_j basis_j(x, x'; theta) for the
coefficients c (and M with ``fit_mass``) by scaled linear least squares, for the
shape parameters theta not given by variable projection
(:mod:`forcestate.fit.separable`), chooses the terms with ``terms="auto"``
(:mod:`forcestate.fit.selection`), and attaches HAC standard errors, 95 %
intervals and correlations (:mod:`forcestate.fit.uncertainty`) and the error
analysis of :mod:`forcestate.planning`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from forcestate.errors import InputError
from forcestate.estimation import States, estimate_states
from forcestate.estimation.spectral import band_force, default_estimator
from forcestate.fit.consistency import band_gain, restore_states
from forcestate.fit.linear import (
    AUTO_GUARD_SAMPLES,
    DEFAULT_GUARD_SAMPLES,
    DEFAULT_SIGN_VELOCITY_FRACTION,
    FitStatistics,
    breakaway_samples,
    fit_linear,
    map_design,
    sample_mask,
)
from forcestate.fit.objective import OBJECTIVES, with_displacement_objective
from forcestate.fit.separable import SeparableFit, default_shape_range, fit_separable
from forcestate.fit.uncertainty import (
    Uncertainty,
    batch_means_uncertainty,
    hac_uncertainty,
    mass_sensitivity,
)
from forcestate.forcemap import ForceStateMap, force_state_map, masked_rms, transmitted_force
from forcestate.model import IdentifiedModel, Parameter
from forcestate.planning import ErrorAnalysis, natural_frequency
from forcestate.recording import Recording
from forcestate.terms import (
    SHAPE_PARAMETERS,
    Group,
    StateData,
    design_matrix,
    get_term,
    parse_terms,
    shape_names,
    unit_of,
)
from forcestate.threads import on_one_blas_thread
from forcestate.version import __version__

if TYPE_CHECKING:  # selection imports scipy.optimize: loaded when terms="auto" runs
    from forcestate.fit.selection import Selection

CONDITION_WARNING = 1.0e4  # scaled-design condition number above which a warning is given
CORRELATION_WARNING = 0.995


@dataclass(frozen=True)
class Identification:
    """Everything an identification produced.

    Attributes
    ----------
    model : IdentifiedModel
        Mass and parameters with units (stderr and ci95 when estimated).
    fit : FitStatistics
        Goodness of fit.
    states : States
        The estimated states used.
    transmitted_force : ndarray, shape (n_samples,)
        F_T = F - M x'' [N] from the estimated acceleration (and the fitted M).
    force_map : ForceStateMap
        The binned transmitted force.
    used : ndarray of bool, shape (n_samples,)
        Samples that entered the fit.
    recording : Recording
        The input record.
    options : dict
        The options the identification ran with.
    warnings : tuple of str
        Warnings from the data, the estimator and the fit.
    uncertainty : Uncertainty or None
        HAC covariance of the fitted quantities.
    analysis : ErrorAnalysis or None
        Mass-error propagation, inertial force ratio, natural frequency.
    selection : Selection or None
        The term selection, with ``terms="auto"``.
    shape_fit : SeparableFit or None
        The shape-parameter search, when one ran.
    """

    model: IdentifiedModel
    fit: FitStatistics
    states: States
    transmitted_force: np.ndarray
    force_map: ForceStateMap
    used: np.ndarray
    recording: Recording
    options: dict = field(default_factory=dict)
    warnings: tuple = ()
    uncertainty: Uncertainty | None = None
    analysis: ErrorAnalysis | None = None
    selection: Selection | None = None
    shape_fit: SeparableFit | None = None

    @property
    def parameters(self) -> dict:
        return self.model.parameters

    def model_transmitted_force(self) -> np.ndarray:
        """F_T of the identified model on the estimated states [N]."""
        return self.model.transmitted_force(
            self.states.displacement, self.states.velocity, self.states.sample_rate
        )

    def to_dict(self) -> dict:
        out = {
            "forcestate_version": __version__,
            **self.model.to_dict(),
            "fit": self.fit.to_dict(),
            "estimation": self.states.to_dict(),
            "map": self.force_map.to_dict(),
            "recording": self.recording.to_dict(),
            "options": dict(self.options),
            "warnings": list(self.warnings),
        }
        if self.uncertainty is not None:
            out["uncertainty"] = self.uncertainty.to_dict()
        if self.analysis is not None:
            out["error_analysis"] = self.analysis.to_dict()
        if self.selection is not None:
            out["selection"] = self.selection.to_dict()
        if self.shape_fit is not None:
            out["shape_search"] = self.shape_fit.to_dict()
        return out

    def summary(self) -> str:
        """A readable parameter table with units, intervals and the fit statistics."""
        lines = [f"{'parameter':<10} {'value':>14} {'stderr':>11} {'95 % interval':>27}  unit"]
        rows = [self.model.mass, *self.model.parameters.values()]
        for p in rows:
            err = (
                f"{p.stderr:11.4g}" if p.stderr is not None else f"{'fixed' if p.fixed else '':>11}"
            )
            ci = f"[{p.ci95[0]:.6g}, {p.ci95[1]:.6g}]" if p.ci95 is not None else ""
            lines.append(f"{p.name:<10} {p.value:14.6g} {err} {ci:>27}  {p.unit}")
        f = self.fit
        lines.append("")
        lines.append(
            f"fit on {f.n_used} {f.on} ({f.n_excluded} excluded): "
            f"RMS residual {f.rms_residual:.4g} N, R^2 {f.r2:.6f}, "
            f"normalised residual {f.normalised_residual:.3g}, "
            f"condition {f.condition_number:.3g}"
        )
        lines.append(f"states: {self.states.estimator} from {', '.join(self.states.channels)}")
        lines.append(self.force_map.summary())
        if self.uncertainty is not None:
            lines.append(self.uncertainty.summary())
        if self.analysis is not None:
            lines.append(self.analysis.summary(self.model.values()))
        if self.selection is not None:
            lines.append(self.selection.summary())
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def _fit_rows(columns, target, used, fit_on, fmap, states):
    """Design and target rows of the fit (samples, or map cell means)."""
    if fit_on == "samples":
        return columns[used], target[used], int((~used).sum())
    return map_design(
        fmap, states.displacement[used], states.velocity[used], columns[used], target[used]
    )


def _band_filter(recording, states):
    """Zero-phase low-pass above the test band, applied to target and columns alike.

    With the mass fitted, white accelerometer noise in the x'' column biases M
    toward zero (errors in variables), most where x'' is nearly collinear with x.
    Filtering F and every design column by the same linear filter keeps the
    equation exact and removes the noise outside the band: a 4th-order
    Butterworth at 10 x the frequency below which 99 % of the force power lies
    (at most 0.4 fs).
    """
    from scipy import signal

    from forcestate.estimation.states import highest_test_frequency

    cutoff = 10.0 * highest_test_frequency(recording.force, recording.sample_rate)
    if cutoff >= 0.4 * recording.sample_rate:
        return None
    sos = signal.butter(4, cutoff, fs=recording.sample_rate, output="sos")
    start = states.settle_samples

    def apply(values):
        out = np.array(values, dtype=float, copy=True)
        out[start:] = signal.sosfiltfilt(sos, out[start:], axis=0)
        return out

    return apply


def _filtered(band, columns):
    return columns if band is None else band(columns)


def _stick_builder(states, stick, direction, fixed_shape):
    """``build(names, shape)``: design rows at the breakaway samples with x' -> 0.

    The velocity of each breakaway sample is replaced by a vanishing value of the
    slip's sign, so the model there gives its static friction level.  Memory terms
    (whose state is integrated over the record) are evaluated on the whole record.
    """
    at_rest = states.velocity.copy()
    at_rest[stick] = direction * 1e-300
    whole = StateData(states.displacement, at_rest, states.sample_rate)
    rows = StateData(states.displacement[stick], at_rest[stick], states.sample_rate)

    def build(names, shape):
        shape = {**shape, **fixed_shape}
        out = np.empty((stick.size, len(names)))
        for j, name in enumerate(names):
            if get_term(name).group == Group.MEMORY:
                out[:, j] = design_matrix((name,), whole, shape)[stick, 0]
            else:
                out[:, j] = design_matrix((name,), rows, shape)[:, 0]
        return out

    return build


def _velocity_reversals(velocity: np.ndarray, used: np.ndarray) -> int:
    """Sign changes of x' over the used samples (walked in chunks: no copies)."""
    count, last = 0, 0.0
    for lo in range(0, velocity.size, 1 << 16):
        signs = np.sign(velocity[lo : lo + (1 << 16)][used[lo : lo + (1 << 16)]])
        signs = signs[signs != 0]
        if signs.size:
            count += int(np.count_nonzero(np.diff(signs))) + int(last != 0 and signs[0] != last)
            last = signs[-1]
    return count


def _jacobian(build_rows, shape, free, coefficients, design):
    """d(model)/d(coefficients, free shapes) on the fit rows."""
    columns = [design]
    for name in free:
        step = 1e-4 * max(abs(shape[name]), 1e-12)
        up = build_rows({**shape, name: shape[name] + step}) @ coefficients
        down = build_rows({**shape, name: max(shape[name] - step, 0.0)}) @ coefficients
        columns.append(((up - down) / (shape[name] + step - max(shape[name] - step, 0.0)))[:, None])
    return np.hstack(columns)


def _parameter(name: str, value: float, errors, fixed: bool = False) -> Parameter:
    """A fitted or fixed quantity with its unit, and its stderr and 95 % interval if known."""
    if errors is not None and name in errors.names:
        se, ci = errors.of(name)
        return Parameter(name, float(value), unit_of(name), se, ci, fixed)
    return Parameter(name, float(value), unit_of(name), fixed=fixed)


def _selection_warnings(selection, names, errors) -> list:
    """A term chosen by ``terms="auto"`` whose final 95 % interval contains zero."""
    if selection is None or errors is None:
        return []
    out = []
    for name in names:
        low, high = errors.of(name)[1]
        if low <= 0.0 <= high:
            out.append(f"selected term {name}: its 95 % interval contains zero")
    return out


def _checked_options(mass, fit_mass: bool, covariance: str, fit_on: str, shape) -> tuple:
    """(fixed mass [kg], 0 when fitted; shape parameters as floats), or InputError."""
    if fit_mass:
        if mass is not None:
            raise InputError("give either a fixed mass or fit_mass, not both")
        fixed_mass = 0.0
    else:
        if mass is None:
            raise InputError("a mass is needed (give --mass KG, or --fit-mass to identify it)")
        fixed_mass = float(mass)
        if not np.isfinite(fixed_mass) or fixed_mass < 0:
            raise InputError(f"mass must be finite and non-negative, got {fixed_mass}")
    if covariance not in ("batch-means", "hac"):
        raise InputError(f"covariance must be 'batch-means' or 'hac', got '{covariance}'")
    if fit_on not in ("samples", "map"):
        raise InputError(f"fit_on must be 'samples' or 'map', got '{fit_on}'")
    shape = {name: float(value) for name, value in (shape or {}).items()}
    for name in shape:
        if name not in SHAPE_PARAMETERS:
            raise InputError(f"unknown shape parameter '{name}'")
    return fixed_mass, shape


def _fit_warnings(fit, labels, names, velocity, used, shape_fit, errors) -> list:
    """Warnings about the fit: rank, conditioning, friction, shape bounds, correlations."""
    warnings = []
    if fit.rank < len(labels):
        warnings.append(
            f"the design is rank deficient ({fit.rank} of {len(labels)}): some "
            "terms are not identifiable from these data"
        )
    condition = fit.statistics.condition_number
    if condition > CONDITION_WARNING:
        warnings.append(
            f"the design is ill-conditioned (condition number {condition:.3g} of the "
            "column-scaled design): the coefficients trade off against each other"
        )
    reversals = _velocity_reversals(velocity, used)
    sign_terms = [n for n in names if get_term(n).uses_sign]
    if sign_terms and reversals < 2:
        warnings.append(
            f"friction term(s) {', '.join(sign_terms)} not identifiable: the fitted "
            f"samples have {reversals} velocity reversal(s)"
        )
    if shape_fit is not None:
        for search in shape_fit.searches:
            if search.at_bound and not (search.name == "x_db" and search.value <= 0):
                warnings.append(
                    f"shape parameter {search.name} = {search.value:.4g} "
                    f"{unit_of(search.name)} is at its search bound "
                    f"[{search.lower:.4g}, {search.upper:.4g}]; it is poorly determined"
                )
    if errors is not None:
        corr = errors.correlation
        for i, a in enumerate(errors.names):
            for j in range(i + 1, len(errors.names)):
                if abs(corr[i, j]) > CORRELATION_WARNING:
                    warnings.append(
                        f"{a} and {errors.names[j]} are correlated {corr[i, j]:+.4f}: "
                        "the data hardly separate them"
                    )
    return warnings


def _parameter_errors(jacobian, residual, values, names, used, *, on: str, covariance: str):
    """Batch-means (default) or HAC covariance of the fitted quantities.

    Fits on samples place each residual at its sample index among all the record's samples
    (``used`` is the mask of the fitted ones); fits on the map use the plain sandwich.
    """
    if on == "samples":
        index, total, bandwidth = np.flatnonzero(used), used.size, None
    else:
        index, total, bandwidth = np.arange(residual.size), residual.size, 0
    if on == "samples" and covariance == "batch-means":
        return batch_means_uncertainty(
            jacobian, residual, values, names, sample_index=index, n_total=total
        )
    return hac_uncertainty(
        jacobian,
        residual,
        values,
        names,
        sample_index=index,
        n_total=total,
        bandwidth=bandwidth,
    )


def _chunkable(names, ranges, on, auto, band, covariance, objective) -> bool:
    """Whether the fit can run on per-chunk statistics (:mod:`forcestate.fit.gram`):
    given terms without memory or free shape parameters, on samples, batch means."""
    memoryless = all(get_term(name).group != Group.MEMORY for name in names)
    plain = covariance == "batch-means" and objective == "equation" and band is None
    return memoryless and plain and not ranges and not auto and on == "samples"


def _fit_chunked(names, state, shape, fit_mass, acceleration, target, used, uncertainty):
    """:func:`forcestate.fit.gram.fit_in_chunks` of the terms (and the mass's x'' column)."""
    from forcestate.fit.gram import fit_in_chunks

    def columns(lo, hi):
        piece = StateData(state.displacement[lo:hi], state.velocity[lo:hi], state.sample_rate)
        block = design_matrix(names, piece, shape)
        return np.column_stack([block, acceleration[lo:hi]]) if fit_mass else block

    return fit_in_chunks(
        columns,
        target,
        used,
        (*names, *(("mass",) if fit_mass else ())),
        n_excluded=int((~used).sum()),
        acceleration=None if fit_mass else acceleration,
        uncertainty=uncertainty,
    )


@on_one_blas_thread
def identify(
    recording: Recording,
    *,
    mass: float | None = None,
    terms="k1,b1",
    shape: dict | None = None,
    fit_mass: bool = False,
    estimator: str | None = "smoother",
    estimator_options: dict | None = None,
    fit_on: str = "samples",
    map_bins=(25, 25),
    map_min_count: int = 3,
    sign_velocity_fraction: float = DEFAULT_SIGN_VELOCITY_FRACTION,
    states: States | None = None,
    uncertainty: bool = True,
    mass_uncertainty: float = 0.02,
    library=None,
    covariance: str = "batch-means",
    restore_gain: bool = True,
    objective: str = "equation",
) -> Identification:
    """Identify the force components of a joint (and optionally its mass) from a recording.

    Parameters
    ----------
    recording : Recording
        Force plus motion channels.
    mass : float, optional
        Effective mass M [kg]; required unless ``fit_mass``.
    terms : str or sequence of str
        Term names (``"k1,b1,k3"``), or ``"auto"`` to choose them from ``library``
        by the relevance rule of :mod:`forcestate.fit.selection` (memory terms are
        never chosen from one record: see :mod:`forcestate.multirecord`).
    shape : dict, optional
        Fixed values of shape parameters (``{"x_db": 1e-3}``); the others the terms
        need are found by variable projection.
    fit_mass : bool
        Identify M [kg] with the coefficients (M multiplies the estimated x'').
    estimator : str or None
        State estimator (see :func:`forcestate.estimation.estimate_states`); None picks
        the default (:func:`forcestate.estimation.spectral.default_estimator`).
    estimator_options : dict, optional
        Passed to the estimator.
    fit_on : str
        ``"samples"`` (every usable sample) or ``"map"`` (one row per non-hole cell).
    map_bins : int or (int, int)
        Grid of the force-state map.
    map_min_count : int
        Cells with fewer samples are holes.
    sign_velocity_fraction : float
        Samples with |x'| below this fraction of max |x'| are left out when a friction
        term is in the model (always with ``terms="auto"``, which also drops the
        sample either side of each such sample; see :mod:`forcestate.fit.linear`).
    states : States, optional
        Already estimated states (skips estimation).
    uncertainty : bool
        Compute HAC standard errors, intervals and correlations.
    mass_uncertainty : float
        Relative uncertainty of a fixed mass propagated into the parameters (0.02).
    library : sequence of str, optional
        Candidates of ``terms="auto"`` (default :data:`forcestate.fit.selection.DEFAULT_LIBRARY`).
    covariance : str
        ``"batch-means"`` (30 contiguous batches, Student-t interval; default) or
        ``"hac"`` (Newey-West with Andrews' bandwidth) for fits on samples; fits on
        the map use the plain sandwich.
    restore_gain : bool
        Divide smoothed states by their in-band gain G(omega) = 1 - c omega^2, designed
        from the smoother's own frequency response over the band where the raw motion
        channels carry power (:mod:`forcestate.fit.consistency`): removes the bias of
        about one standard error that the smoother's shrinkage of the harmonics of a
        nonlinear joint gives k1 and k3.  On by default (only the smoother is
        affected); the streamed pipeline does not restore yet, so it equals
        ``restore_gain=False``.
    objective : str
        ``"equation"`` (force residual) or ``"displacement"`` (compliance-weighted, see
        :mod:`forcestate.fit.objective`).

    Returns
    -------
    Identification
    """
    auto = isinstance(terms, str) and terms.strip() == "auto"
    if auto:
        from forcestate.fit.selection import DEFAULT_LIBRARY, select_terms

        library = DEFAULT_LIBRARY if library is None else library
    names = parse_terms(library if auto else terms)
    fixed_mass, shape = _checked_options(mass, fit_mass, covariance, fit_on, shape)
    if objective not in OBJECTIVES:
        raise InputError(f"objective must be one of {', '.join(OBJECTIVES)}, got '{objective}'")
    if objective == "displacement" and fit_on != "samples":
        raise InputError("the displacement objective fits on samples; drop --fit-on map")
    if estimator is None:
        estimator = default_estimator(recording, objective)
    own_states = states is None  # estimated here: its arrays may be overwritten
    if own_states:
        states = estimate_states(recording, estimator, **(estimator_options or {}))
    force, cutoff = band_force(recording, states, estimator_options)
    gain = None
    if restore_gain and states.estimator == "smoother" and not states.gain_restored:
        gain = band_gain(recording, states)
        if gain is not None:
            states = restore_states(states, gain, in_place=own_states)
    acceleration = states.acceleration
    target = transmitted_force(force, acceleration, fixed_mass)
    band = _band_filter(recording, states) if fit_mass else None
    fit_target = target if band is None else band(target)
    used = sample_mask(
        states.velocity,
        names,
        settle_samples=states.settle_samples,
        tail_samples=states.settle_samples if states.estimator in ("smoother", "spectral") else 0,
        sign_velocity_fraction=sign_velocity_fraction,
        velocity_std=states.velocity_std,
        guard_samples=AUTO_GUARD_SAMPLES if auto else DEFAULT_GUARD_SAMPLES,
    )
    fmap = force_state_map(
        states.displacement,
        states.velocity,
        target,
        bins=map_bins,
        min_count=map_min_count,
        mask=used,
    )
    state = StateData(states.displacement, states.velocity, states.sample_rate)
    ranges = {
        name: default_shape_range(
            name, states.displacement[used], states.velocity[used], states.sample_rate
        )
        for name in shape_names(names)
        if name not in shape
    }
    selection = None
    if auto:
        extra = None
        if fit_mass:
            extra = (acceleration if band is None else band(acceleration))[used]
        if fit_on == "map":
            raise InputError("terms='auto' fits on samples; use fit_on='samples'")
        stick_rows = None
        if not fit_mass:
            stick, direction = breakaway_samples(states.velocity, used, states.velocity_std)
            stick_rows = (_stick_builder(states, stick, direction, shape), target[stick], stick)
        # selected on the unfiltered rows: the low-pass that keeps the fitted mass free of
        # the accelerometer noise also spreads the force of the unfitted sticking samples
        # (which no friction column describes) into the fitted ones
        selection = select_terms(
            lambda ns, sh: design_matrix(ns, state, {**sh, **shape})[used],
            target[used],
            ranges,
            library=names,
            extra_column=None if extra is None else acceleration[used],
            stick_rows=stick_rows,
            row_index=np.flatnonzero(used),
            mass_force=None if fit_mass else mass_uncertainty * fixed_mass * acceleration[used],
        )
        names = selection.terms
        if not names:
            raise InputError("term selection found no term that explains the force")
        ranges = {k: v for k, v in ranges.items() if k in shape_names(names)}
    labels = (*names, *(("mass",) if fit_mass else ()))

    def build_columns(values):
        columns = design_matrix(names, state, values)
        if fit_mass:
            columns = np.column_stack([columns, acceleration])
        return columns if band is None else band(columns)

    def build_rows(values):
        return _fit_rows(build_columns(values), fit_target, used, fit_on, fmap, states)[0]

    shape_fit = design = None
    on = "map" if fit_on == "map" else "samples"
    chunked = _chunkable(names, ranges, on, auto, band, covariance, objective)
    if chunked:  # fixed terms on samples: per-chunk statistics, no design of the record
        fit = _fit_chunked(
            names, state, shape, fit_mass, acceleration, fit_target, used, uncertainty
        )
    elif ranges:
        _, rows_target, n_excl = _fit_rows(
            build_columns({**shape, **{k: r.grid[0] for k, r in ranges.items()}}),
            fit_target,
            used,
            fit_on,
            fmap,
            states,
        )
        shape_fit = fit_separable(
            build_rows, rows_target, labels, ranges, fixed_shape=shape, n_excluded=n_excl
        )
        shape = dict(shape_fit.shape)
        fit = shape_fit.linear
        if on == "map":
            fit = fit_linear(shape_fit.design, rows_target, labels, n_excluded=n_excl, on="map")
    else:
        design, rows_target, n_excl = _fit_rows(
            build_columns(shape), fit_target, used, fit_on, fmap, states
        )
        fit = fit_linear(design, rows_target, labels, n_excluded=n_excl, on=on)
    values = dict(zip(labels, (float(c) for c in fit.coefficients), strict=True))
    fitted_mass = values.pop("mass") if fit_mass else fixed_mass
    transmitted = transmitted_force(force, acceleration, fitted_mass) if fit_mass else target
    if fit_mass:
        fmap = force_state_map(
            states.displacement,
            states.velocity,
            transmitted,
            bins=map_bins,
            min_count=map_min_count,
            mask=used,
        )

    free = tuple(ranges)
    errors = None
    analysis_sensitivity = {}
    all_names = (*labels, *free)
    if chunked:
        errors = fit.uncertainty
        if fit.mass_sensitivity is not None:
            sens = fit.mass_sensitivity
            analysis_sensitivity = dict(zip(all_names, (float(s) for s in sens), strict=True))
    else:
        design_rows = design if not ranges else build_rows(shape)  # the fit's rows
        jacobian = _jacobian(build_rows, shape, free, fit.coefficients, design_rows)
        all_values = np.array([*fit.coefficients, *(shape[k] for k in free)])
        if uncertainty:
            errors = _parameter_errors(
                jacobian, fit.residual, all_values, all_names, used, on=on, covariance=covariance
            )
        if not fit_mass and on == "samples":
            sens = mass_sensitivity(jacobian, acceleration[used])
            analysis_sensitivity = dict(zip(all_names, (float(s) for s in sens), strict=True))

    mass_parameter = Parameter("mass", fixed_mass, "kg", fixed=True)
    if fit_mass:
        mass_parameter = _parameter("mass", fitted_mass, errors)
    parameters = {name: _parameter(name, values[name], errors) for name in names}
    for name, value in shape.items():
        parameters[name] = _parameter(name, value, errors, fixed=name not in free)
    model = IdentifiedModel(mass_parameter, parameters, tuple(names))

    inertial = abs(fitted_mass) * masked_rms(acceleration, used)
    applied = masked_rms(recording.force, used)
    from forcestate.fit.separable import dominant_frequency

    analysis = ErrorAnalysis(
        None if fit_mass else float(mass_uncertainty),
        analysis_sensitivity,
        inertial / applied if applied > 0 else float("nan"),
        natural_frequency(values.get("k1"), fitted_mass),
        dominant_frequency(states.displacement, states.sample_rate, mask=used),
        float(fitted_mass),
    )
    warnings = [
        *recording.warnings,
        *states.warnings,
        *_fit_warnings(fit, labels, names, states.velocity, used, shape_fit, errors),
        *_selection_warnings(selection, names, errors),
        *analysis.warnings(),
    ]
    options = {
        "terms": "auto" if auto else list(names),
        "estimator": states.estimator,
        "fit_on": fit_on,
        "fit_mass": bool(fit_mass),
        "map_bins": list(np.broadcast_to(map_bins, (2,)).tolist()),
        "map_min_count": map_min_count,
        "sign_velocity_fraction": sign_velocity_fraction,
        "shape": {k: v for k, v in shape.items() if k not in free},
        "mass_uncertainty": mass_uncertainty,
        "covariance": covariance,
        "restore_gain": bool(restore_gain),
        "band_gain": None if gain is None else gain.to_dict(),
        "objective": "equation",
        "spectral_cutoff": cutoff,
    }
    result = Identification(
        model,
        fit.statistics,
        states,
        transmitted,
        fmap,
        used,
        recording,
        options,
        tuple(warnings),
        errors,
        analysis,
        selection,
        shape_fit,
    )
    return with_displacement_objective(result) if objective == "displacement" else result
