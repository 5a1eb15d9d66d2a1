"""The force-state mapping pipeline in one call, like pvlib's ``ModelChain``.

recording -> estimate_states -> transmitted_force -> force_state_map -> fit -> Identification

The fit step solves F = M x'' + sum_j c_j basis_j(x, x'; theta) for the
coefficients c (and M with ``fit_mass``) by scaled linear least squares, for the
shape parameters theta not given by variable projection
(:mod:`forcestate.fit.separable`), chooses the terms with ``terms="auto"``
(:mod:`forcestate.fit.selection`), and attaches HAC standard errors, 95 %
intervals and correlations (:mod:`forcestate.fit.uncertainty`) and the error
analysis of :mod:`forcestate.planning`.

:func:`identify` runs named steps, each a function of this module: the checked request
(:func:`_request`), the states (:func:`_estimated_states`), the fitted rows
(:func:`_fit_data`), the term selection (:func:`_selected`), the solve (:func:`_solve`),
the uncertainty (:func:`_uncertainty`), the model and its error analysis
(:func:`_model`, :func:`_analysis`) and the record of the options (:func:`_options`).
The result class is :class:`forcestate.identification.Identification`; the rows, the
Jacobian and the covariance are in :mod:`forcestate.fit.problem`, the warnings in
:mod:`forcestate.fit.diagnostics`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from forcestate.errors import InputError
from forcestate.estimation import States, estimate_states
from forcestate.estimation.spectral import band_force, default_estimator
from forcestate.fit.auto_terms import select_on_rows, selection_stick_rows
from forcestate.fit.consistency import BandGain, band_gain, restore_states
from forcestate.fit.diagnostics import fit_warnings, selection_warnings
from forcestate.fit.linear import (
    DEFAULT_SIGN_VELOCITY_FRACTION,
    LinearFit,
    fit_linear,
)
from forcestate.fit.objective import (
    OBJECTIVES,
    choose_by_holdout,
    with_displacement_objective,
)
from forcestate.fit.problem import (
    FitData,
    chunkable,
    fit_chunked,
    fit_coverage,
    fit_data,
    fitted_parameter,
    jacobian,
    parameter_errors,
    shape_ranges,
)
from forcestate.fit.separable import (
    SeparableFit,
    ShapeRange,
    fit_separable,
)
from forcestate.fit.uncertainty import Uncertainty, mass_sensitivity
from forcestate.forcemap import force_state_map, masked_rms, transmitted_force
from forcestate.identification import Identification
from forcestate.model import IdentifiedModel, Parameter, checked_shapes, passivity_warnings
from forcestate.pages import release_pages, small_pages
from forcestate.planning import ErrorAnalysis, natural_frequency
from forcestate.recording import Recording, check_recording
from forcestate.terms import (
    parse_terms,
    shape_names,
)
from forcestate.threads import on_one_blas_thread

if TYPE_CHECKING:  # selection imports scipy.optimize: loaded when terms="auto" runs
    from forcestate.fit.gram import ChunkedFit
    from forcestate.fit.selection import Selection

__all__ = ["Identification", "identify"]


@dataclass(frozen=True)
class _Request:
    """The checked options of one identification (see :func:`identify` for each).

    Attributes
    ----------
    auto : bool
        Terms chosen by the selection (``terms="auto"``).
    names : tuple of str
        The terms given, or the candidate library with ``auto``.
    fixed_mass : float
        The given mass M [kg]; 0 when it is fitted.
    fit_mass : bool
        M fitted with the coefficients.
    shape : dict of str to float
        The shape parameters held fixed [SI]: given, or (``estimated_shape``) found by the
        term selection.
    fit_on : str
        ``"samples"`` or ``"map"``.
    objective : str
        ``"equation"`` or ``"displacement"``.
    map_bins : tuple of int
        Grid of the force-state map.
    map_min_count : int
        Cells with fewer samples are holes.
    sign_velocity_fraction : float
        Friction samples' velocity floor, a fraction of max |x'|.
    mass_uncertainty : float
        Relative uncertainty of a fixed mass.
    covariance : str
        ``"batch-means"`` or ``"hac"``.
    restore_gain : bool
        Restore the smoother's in-band gain.
    uncertainty : bool
        Compute the covariance of the fitted quantities.
    estimated_shape : tuple of str
        The names in ``shape`` whose values the term selection of the displacement
        objective found (held in the fit, but estimated: not the user's, not ``fixed``).
    """

    auto: bool
    names: tuple[str, ...]
    fixed_mass: float
    fit_mass: bool
    shape: dict[str, float]
    fit_on: str
    objective: str
    map_bins: tuple[int, int]
    map_min_count: int
    sign_velocity_fraction: float
    mass_uncertainty: float
    covariance: str
    restore_gain: bool
    uncertainty: bool
    estimated_shape: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        """The options as the JSON ``options`` records them (before the fit's own)."""
        return {
            "fit_on": self.fit_on,
            "fit_mass": self.fit_mass,
            "map_bins": list(self.map_bins),
            "map_min_count": self.map_min_count,
            "sign_velocity_fraction": self.sign_velocity_fraction,
        }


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
    return fixed_mass, shape


def _request(*, terms, library, mass, fit_mass: bool, shape, map_bins, **options) -> _Request:
    """Step 1: the checked options (InputError on any bad one), before any numerics."""
    auto = isinstance(terms, str) and terms.strip() == "auto"
    if auto:
        from forcestate.fit.selection import DEFAULT_LIBRARY

        library = DEFAULT_LIBRARY if library is None else library
    names = parse_terms(library if auto else terms)
    fit_on, objective = options["fit_on"], options["objective"]
    fixed_mass, shape = _checked_options(mass, fit_mass, options["covariance"], fit_on, shape)
    shape = checked_shapes(shape, names)
    if objective not in OBJECTIVES:
        raise InputError(f"objective must be one of {', '.join(OBJECTIVES)}, got '{objective}'")
    if objective == "displacement" and fit_on != "samples":
        raise InputError("the displacement objective fits on samples; drop --fit-on map")
    bins = tuple(np.broadcast_to(map_bins, (2,)).tolist())
    return _Request(auto, names, fixed_mass, bool(fit_mass), shape, map_bins=bins, **options)


def _estimated_states(
    recording: Recording,
    states: States | None,
    estimator: str | None,
    estimator_options: dict | None,
    request: _Request,
) -> tuple[States, np.ndarray, float | None, BandGain | None]:
    """Step 2: (states, force [N], spectral cut-off [Hz] or None, the restored gain or None)."""
    if estimator is None:
        estimator = default_estimator(recording, request.objective)
    own_states = states is None  # estimated here: its arrays may be overwritten
    if own_states:
        states = estimate_states(recording, estimator, **(estimator_options or {}))
    force, cutoff = band_force(recording, states, estimator_options)
    gain = None
    if request.restore_gain and states.estimator == "smoother" and not states.gain_restored:
        gain = band_gain(recording, states)
        if gain is not None:
            states = restore_states(states, gain, in_place=own_states)
    for role in recording.motion_roles:  # read from here on only by figures, if at all
        release_pages(recording.get(role))
    return states, force, cutoff, gain


def _rows_of(recording: Recording, states: States, force: np.ndarray, request: _Request):
    """Step 3: the target, the used samples and their map (:func:`fit_data`)."""
    return fit_data(
        recording,
        states,
        force,
        request.names,
        auto=request.auto,
        fixed_mass=request.fixed_mass,
        fit_mass=request.fit_mass,
        fit_on=request.fit_on,
        sign_velocity_fraction=request.sign_velocity_fraction,
        map_bins=request.map_bins,
        map_min_count=request.map_min_count,
    )


def _chosen_terms(
    recording: Recording, data: FitData, request: _Request
) -> tuple[Selection, tuple[str, ...], dict | None, _Request]:
    """Step 4, with ``terms="auto"``: (the selection, the chosen terms, the hold-out choice
    of the displacement objective or None, the request with the shape values the hold-out
    fixed)."""
    ranges = shape_ranges(data, request.names, request.shape)
    fixed_mass = None if request.fit_mass else request.fixed_mass
    common = {"library": request.names, "shape": request.shape, "fixed_mass": fixed_mass}
    common["mass_uncertainty"] = request.mass_uncertainty
    displacement = request.objective == "displacement"  # its sticks zeroed if it sticks
    rows_kept = selection_stick_rows(data, ranges, **common) if displacement else None
    selection = select_on_rows(
        data, ranges, fit_on=request.fit_on, objective=request.objective, kept=rows_kept, **common
    )
    names, holdout = selection.terms, None
    if request.objective == "displacement":  # the hold-out decides; shapes of the weighted rows
        holdout = choose_by_holdout(
            recording,
            data.force,
            data.states,
            selection,
            mass=fixed_mass,
            shape=request.shape,
            used=rows_kept,
        )
        names = tuple(holdout["terms"])
        if not names:
            raise InputError("term selection found no term that explains the force")
        kept = {k: v for k, v in selection.shape.items() if k in shape_names(names)}
        estimated = tuple(k for k in kept if k not in request.shape)
        request = replace(request, shape={**kept, **request.shape}, estimated_shape=estimated)
    return selection, names, holdout, request


@dataclass(frozen=True)
class _Solution:
    """The solve of the fit rows.

    Attributes
    ----------
    names : tuple of str
        The terms fitted.
    labels : tuple of str
        The fitted quantities: the terms, then ``mass`` when it is fitted.
    free : tuple of str
        The shape parameters found by the search.
    fit : LinearFit or ChunkedFit
        The coefficients (and M last with a fitted mass) at the final shape values; a
        :class:`~forcestate.fit.gram.ChunkedFit` (with its own uncertainty and mass
        sensitivity) when the fit ran on per-chunk statistics.
    shape : dict of str to float
        Every shape parameter's value, given or found [SI].
    shape_fit : SeparableFit or None
        The shape search, when one ran.
    design : ndarray, shape (n_rows, n_labels), or None
        The fit's design rows at ``shape`` (None when fitted in chunks: never built).
    """

    names: tuple[str, ...]
    labels: tuple[str, ...]
    free: tuple[str, ...]
    fit: LinearFit | ChunkedFit
    shape: dict[str, float]
    shape_fit: SeparableFit | None
    design: np.ndarray | None

    @property
    def values(self) -> dict[str, float]:
        """The fitted coefficients (and ``mass``) by name [SI]."""
        return dict(zip(self.labels, (float(c) for c in self.fit.coefficients), strict=True))


def _solve(
    data: FitData, names: tuple[str, ...], ranges: dict[str, ShapeRange], request: _Request
) -> _Solution:
    """Step 5: linear least squares, and variable projection over the free shape values."""
    shape, on, fit_mass = request.shape, data.on, request.fit_mass
    labels, free = (*names, *(("mass",) if fit_mass else ())), tuple(ranges)

    def build_rows(values):
        return data.rows(data.columns(names, values, fit_mass))[0]

    plain = request.covariance == "batch-means" and request.objective == "equation"
    if plain and not request.auto and not ranges and chunkable(data, names):
        # given memoryless terms on samples: per-chunk statistics, no design of the record
        fit = fit_chunked(data, names, shape, fit_mass, uncertainty=request.uncertainty)
        return _Solution(names, labels, free, fit, shape, None, None)
    if not ranges:
        design, rows_target, n_excl = data.rows(data.columns(names, shape, fit_mass))
        fit = fit_linear(design, rows_target, labels, n_excluded=n_excl, on=on)
        return _Solution(names, labels, free, fit, shape, None, design)
    start = {**shape, **{k: r.grid[0] for k, r in ranges.items()}}
    _, rows_target, n_excl = data.rows(data.columns(names, start, fit_mass))
    shape_fit = fit_separable(
        build_rows, rows_target, labels, ranges, fixed_shape=shape, n_excluded=n_excl
    )
    fit = shape_fit.linear
    if on == "map":
        fit = fit_linear(shape_fit.design, rows_target, labels, n_excluded=n_excl, on="map")
    final = dict(shape_fit.shape)
    return _Solution(names, labels, free, fit, final, shape_fit, build_rows(final))


def _uncertainty(
    data: FitData, solution: _Solution, request: _Request
) -> tuple[Uncertainty | None, dict[str, float]]:
    """Step 6: (covariance of the fitted quantities or None, d(value)/d(M) of each [SI/kg])."""
    fit, shape, free = solution.fit, solution.shape, solution.free
    all_names = (*solution.labels, *free)
    if solution.design is None:  # fitted in chunks: its own batch-means covariance
        sens = fit.mass_sensitivity
        sensitivity = {} if sens is None else dict(zip(all_names, map(float, sens), strict=True))
        return fit.uncertainty, sensitivity

    def build_rows(values):
        return data.rows(data.columns(solution.names, values, request.fit_mass))[0]

    jac = jacobian(build_rows, shape, free, fit.coefficients, solution.design)
    all_values = np.array([*fit.coefficients, *(shape[k] for k in free)])
    errors = None
    if request.uncertainty:
        errors = parameter_errors(
            jac,
            fit.residual,
            all_values,
            all_names,
            data.used,
            on=data.on,
            covariance=request.covariance,
        )
    sensitivity = {}
    if not request.fit_mass and data.on == "samples":
        sens = mass_sensitivity(jac, data.states.acceleration[data.used])
        sensitivity = dict(zip(all_names, (float(s) for s in sens), strict=True))
    return errors, sensitivity


def _model(solution: _Solution, errors: Uncertainty | None, request: _Request) -> IdentifiedModel:
    """Step 7: the identified model, every quantity with its unit and interval."""
    values = solution.values
    mass_parameter = Parameter("mass", request.fixed_mass, "kg", fixed=True)
    if request.fit_mass:
        mass_parameter = fitted_parameter("mass", values["mass"], errors)
    parameters = {name: fitted_parameter(name, values[name], errors) for name in solution.names}
    for name, value in solution.shape.items():  # fixed: given by the user
        fixed = name not in solution.free and name not in request.estimated_shape
        parameters[name] = fitted_parameter(name, value, errors, fixed=fixed)
    return IdentifiedModel(mass_parameter, parameters, tuple(solution.names))


def _analysis(
    recording: Recording,
    data: FitData,
    model: IdentifiedModel,
    sensitivity: dict[str, float],
    request: _Request,
) -> ErrorAnalysis:
    """Step 8: mass-error propagation, inertial force ratio, natural and motion frequency."""
    from forcestate.fit.diagnostics import motion_frequency

    states, used, fitted_mass = data.states, data.used, model.mass.value
    inertial = abs(fitted_mass) * masked_rms(states.acceleration, used)
    applied = masked_rms(recording.force, used)
    k1 = model.parameters["k1"].value if "k1" in model.parameters else None
    return ErrorAnalysis(
        None if request.fit_mass else float(request.mass_uncertainty),
        sensitivity,
        inertial / applied if applied > 0 else float("nan"),
        natural_frequency(k1, fitted_mass),
        motion_frequency(states.displacement, states.velocity, used),
        float(fitted_mass),
    )


def _options(
    request: _Request,
    solution: _Solution,
    states: States,
    gain: BandGain | None,
    cutoff: float | None,
) -> dict:
    """Step 9: the options the identification ran with (the JSON ``options``): ``shape``
    the values the user gave (with ``terms="auto"`` also those of terms not chosen), not
    those found by a shape search or held from the term selection."""
    estimated = (*solution.free, *request.estimated_shape)
    given = {k: v for k, v in solution.shape.items() if k not in estimated}
    given.update({k: v for k, v in request.shape.items() if k not in estimated})
    return {
        "terms": "auto" if request.auto else list(solution.names),
        "estimator": states.estimator,
        **request.to_dict(),
        "shape": given,
        "mass_uncertainty": request.mass_uncertainty,
        "covariance": request.covariance,
        "restore_gain": bool(request.restore_gain),
        "band_gain": None if gain is None else gain.to_dict(),
        "objective": "equation",
        "spectral_cutoff": cutoff,
    }


def _identification(recording, data, request, selection, solution, gain, cutoff):
    """Steps 6-9 on the solved fit: uncertainty, model, analysis, warnings and the result."""
    states, used = data.states, data.used
    errors, sensitivity = _uncertainty(data, solution, request)
    model = _model(solution, errors, request)
    fitted_mass = model.mass.value
    fmap = data.fmap
    transmitted = data.target  # F - M x'' with the given mass
    if request.fit_mass:
        transmitted = transmitted_force(data.force, states.acceleration, fitted_mass)
        x, v = states.displacement, states.velocity
        bins, min_count = request.map_bins, request.map_min_count
        fmap = force_state_map(x, v, transmitted, bins=bins, min_count=min_count, mask=used)
    analysis = _analysis(recording, data, model, sensitivity, request)
    names, shape_fit = solution.names, solution.shape_fit
    fit_notes = fit_warnings(
        solution.fit, solution.labels, names, states.velocity, used, shape_fit, errors
    )
    n_fitted = len(solution.labels) + len(solution.free)
    fit_notes += fit_coverage(data, solution.fit.statistics, n_fitted, names, request)
    warnings = (
        *recording.warnings,
        *states.warnings,
        *fit_notes,
        *selection_warnings(selection, names, errors),
        *analysis.warnings(),
        *passivity_warnings(model),  # last, as every engine's result (stream.result.finish)
    )
    return Identification(
        model=model,
        fit=solution.fit.statistics,
        states=states,
        transmitted_force=transmitted,
        force_map=fmap,
        used=used,
        recording=recording,
        options=_options(request, solution, states, gain, cutoff),
        warnings=warnings,
        uncertainty=errors,
        analysis=analysis,
        selection=selection,
        shape_fit=shape_fit,
    )


@on_one_blas_thread
@small_pages()  # record-sized arrays on small pages (see forcestate.pages)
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
        never chosen from one record: see :mod:`forcestate.multirecord`); with
        ``objective="displacement"`` judged on the compliance-weighted rows, the set's
        size chosen by a hold-out free run (:mod:`forcestate.fit.objective`).  The
        chosen terms are then fitted exactly as if they had been given (their own sample
        mask and shape search), so their values and intervals are those of that run.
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
        affected), in memory and streamed alike.
    objective : str
        ``"equation"`` (force residual) or ``"displacement"`` (compliance-weighted, see
        :mod:`forcestate.fit.objective`).

    Returns
    -------
    Identification
    """
    recording = check_recording(recording, caller="identify")
    request = _request(
        terms=terms,
        library=library,
        mass=mass,
        fit_mass=fit_mass,
        shape=shape,
        map_bins=map_bins,
        fit_on=fit_on,
        objective=objective,
        map_min_count=map_min_count,
        sign_velocity_fraction=sign_velocity_fraction,
        mass_uncertainty=mass_uncertainty,
        covariance=covariance,
        restore_gain=restore_gain,
        uncertainty=uncertainty,
    )
    states, force, cutoff, gain = _estimated_states(
        recording, states, estimator, estimator_options, request
    )
    data = _rows_of(recording, states, force, request)
    selection = holdout = None
    given = request
    if request.auto:  # chosen, then fitted as if given: their own mask and shape search
        selection, names, holdout, request = _chosen_terms(recording, data, request)
        used_shape = {k: v for k, v in request.shape.items() if k in shape_names(names)}
        given = replace(request, auto=False, names=names, shape=used_shape)  # no orphan shapes
        data = _rows_of(recording, states, force, given)
    names = given.names
    solution = _solve(data, names, shape_ranges(data, names, given.shape), given)
    result = _identification(recording, data, request, selection, solution, gain, cutoff)
    if holdout is not None:
        result = replace(result, options={**result.options, "holdout": holdout})
    return with_displacement_objective(result) if objective == "displacement" else result
