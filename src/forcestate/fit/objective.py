"""The fit objective: equation error, or the compliance-weighted displacement objective.

``equation``      F = M x'' + sum_j c_j phi_j(x, x') solved by (column-scaled) linear
                  least squares on the estimated states: every sample's force residual
                  weighted equally (the paper's fit).
``displacement``  the same linear equation with every column and the force filtered by
                  the compliance G(jw) = 1 / (M (jw)^2 + b1 jw + k1) of the previous
                  pass's linear part, and refitted ``iterations`` times (3).  The filtered
                  residual G (F - M x'' - F_T) approximates the displacement error of a
                  free-run simulation, so the fit weights frequencies as the simulation
                  error does (the Steiglitz-McBride idea); it is still a linear
                  least-squares fit on the estimation data, and it is the natural start of
                  ``--refine simulation``.

The filter is chosen from the estimation data alone: its first pass is the equation-error
fit of the same terms (or, when the terms lack ``k1`` or ``b1``, a linear M, b1, k1 fit
of the same states), its later passes the previous pass; the filter is applied by the FFT
over the whole record and the samples within ``settle_samples`` of either end are left
out.  Shape parameters (x_db, p, v_s, ...) are held at the values given (by the user, or
found by the equation-error fit's variable projection).  The filter mixes neighbouring
samples, so leaving filtered rows out would not remove what the samples outside the fit
contribute: instead the samples the equation-error fit leaves out (``used`` False: the
friction velocity floor of ``sign_velocity_fraction``, where the sticking force is not the
model's F_F sign(x')) are set to zero in every column and in the force before the filter.
The filter is linear and reads only the fitted samples, so wherever the model holds on
them the filtered equation holds on every row between the edges, all of which are fitted
(as :func:`forcestate.fit.problem.masked_band` for the band filter of a fitted mass).
Without that, a noise-free Coulomb joint's sticks gave b1 14.0 N s/m for 20 and F_F 3.7 N
for 5, a free run 60 times worse than the equation-error fit's.

Term selection (``--terms auto``) with this objective judges every term in the domain
the objective fits: :func:`selection_weighting` filters the design columns and the target
by the compliance of a linear M, b1, k1 fit of the same states and keeps the rows between
the edges, and :func:`forcestate.fit.selection.select_terms` runs its search and its
relevance tests on them, so a term's unique "force" there is k1 times the displacement it
explains.  A free run is sensitive to terms far below the force-domain floor (0.2 % of the
RMS force: a Silverbox term moving the displacement by 0.02 mV, 0.05 % of its RMS, still
changes a 0.3 mV free-run error), so the selection proposes with the lower floor
:data:`SELECTION_MIN_EFFECT` and the estimation data decide the size:
:func:`choose_by_holdout` fits the proposed set and its nested subsets (the weakest move
removed in turn, down to what the default floor keeps) on the first 80 % of the record and
keeps the smallest set whose free run (``simulate --initial measured``) on the last 20 %
has an RMS error within 1 % of the best.  The candidates and their hold-out errors are in the JSON
(``options.holdout``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from forcestate.errors import InputError
from forcestate.fit.linear import fit_linear
from forcestate.model import (
    IdentifiedModel,
    Parameter,
    passivity_warnings,
    without_passivity_warnings,
)
from forcestate.terms import Group, StateData, design_matrix, get_term, parse_terms, unit_of

OBJECTIVES = ("equation", "displacement")
DEFAULT_ITERATIONS = 3


def _linear_filter(values: dict, mass: float, omega: np.ndarray) -> np.ndarray:
    response = 1.0 / (-mass * omega**2 + 1j * values["b1"] * omega + values["k1"])
    return response / (abs(response[0]) or 1.0)


def _auxiliary_linear(design_states: np.ndarray, target: np.ndarray, keep, fit_mass: bool):
    """(b1, k1[, mass]) of a linear fit of the same states, for the first filter."""
    columns = design_states if fit_mass else design_states[:, 1:]
    names = ("mass", "b1", "k1") if fit_mass else ("b1", "k1")
    return fit_linear(columns[keep], target[keep], names).as_dict()


def compliance_weighted_fit(
    force,
    states,
    terms,
    *,
    mass: float | None = None,
    shape: dict | None = None,
    iterations: int = DEFAULT_ITERATIONS,
    used: np.ndarray | None = None,
) -> tuple:
    """Fit F = M x'' + sum_j c_j phi_j(x, x') weighted by the linear compliance.

    Parameters
    ----------
    force : array_like, shape (n_samples,)
        Applied force F [N] (low-passed as the states are, for spectral states).
    states : States
        Estimated states of the same record.
    terms : str or sequence of str
        Term names.
    mass : float, optional
        Fixed mass M [kg]; by default M is fitted as one more linear coefficient.
    shape : dict, optional
        Values of the shape parameters the terms need, held fixed.
    iterations : int
        Refits with the compliance filter of the previous pass (>= 1).
    used : ndarray of bool, shape (n_samples,), optional
        The samples where the model holds (the equation-error fit's); the others are
        zeroed in every column and in the force before the filter.  Default: all.

    Returns
    -------
    (IdentifiedModel, FitStatistics)
        The model and the statistics of the last (filtered) fit.
    """
    names = parse_terms(terms)
    if int(iterations) < 1:
        raise InputError(f"the displacement objective needs at least 1 iteration, got {iterations}")
    force = np.asarray(force, dtype=float)
    if force.shape != (states.n_samples,):
        raise InputError("force and states differ in length")
    rate, n = states.sample_rate, states.n_samples
    fit_mass = mass is None
    shape = {name: float(value) for name, value in (shape or {}).items()}
    state = StateData(states.displacement, states.velocity, rate)
    basis = design_matrix(names, state, shape)
    target = force if fit_mass else force - float(mass) * states.acceleration
    design = np.column_stack([states.acceleration, basis]) if fit_mass else basis
    columns = (("mass",) if fit_mass else ()) + names
    edge = max(int(states.settle_samples), n // 200)
    if n - 2 * edge < 4 * len(columns):
        raise InputError(f"{n} samples are too few for the displacement objective")
    keep = slice(edge, n - edge)
    fitted = np.ones(n, dtype=bool) if used is None else np.asarray(used, dtype=bool)
    if fitted.shape != (n,):
        raise InputError("the used-sample mask and the states differ in length")
    first = np.zeros(n, dtype=bool)  # the first (unfiltered) pass: fitted samples only
    first[keep] = fitted[keep]
    if np.count_nonzero(first) < 4 * len(columns):
        raise InputError(f"{np.count_nonzero(first)} fitted samples are too few for the fit")
    omega = 2.0 * np.pi * np.fft.rfftfreq(n, 1.0 / rate)
    rows = np.column_stack([design, target])
    spectra = np.fft.rfft(np.where(fitted[:, None], rows, 0.0), axis=0)
    linear_states = np.column_stack([states.acceleration, states.velocity, states.displacement])
    values = dict(
        zip(columns, fit_linear(design[first], target[first], columns).coefficients, strict=True)
    )
    if not {"k1", "b1"} <= set(names):
        values = {**_auxiliary_linear(linear_states, target, first, fit_mass), **values}
    for _ in range(int(iterations)):
        current_mass = values["mass"] if fit_mass else float(mass)
        if not current_mass > 0:
            raise InputError(f"the fitted mass is not positive ({current_mass:.4g} kg)")
        response = _linear_filter(values, current_mass, omega)
        filtered = np.fft.irfft(spectra * response[:, None], n, axis=0)
        fit = fit_linear(filtered[keep, :-1], filtered[keep, -1], columns, n_excluded=2 * edge)
        linear = values if not {"k1", "b1"} <= set(names) else {}
        values = {**linear, **fit.as_dict()}
    fitted_mass = values["mass"] if fit_mass else float(mass)
    if not fitted_mass > 0:
        raise InputError(f"the fitted mass is not positive ({fitted_mass:.4g} kg)")
    parameters = {name: Parameter(name, float(values[name]), unit_of(name)) for name in names}
    for name, value in shape.items():
        parameters[name] = Parameter(name, value, unit_of(name), fixed=True)
    mass_parameter = Parameter("mass", float(fitted_mass), "kg", fixed=not fit_mass)
    return IdentifiedModel(mass_parameter, parameters, names), fit.statistics


@dataclass(frozen=True)
class ComplianceWeighting:
    """The compliance filter of the displacement objective as a map of whole-record columns.

    ``weighting(columns)`` filters each column (shape (n_samples,) or (n_samples, k)),
    its samples outside ``fitted`` set to zero first, by the normalised compliance
    G(jw) / |G(0)| over the whole record and returns the rows between the edges, the
    domain in which :func:`compliance_weighted_fit` measures its residual (force units:
    k1 times the displacement error).  The FFT runs on the record zero-padded to a fast
    length (``fft_length``, scipy's ``next_fast_len``: a length with a large prime factor
    is 20-30 times slower, and the selection filters thousands of columns); the padding
    only changes the start-up transient inside the edges left out.

    Attributes
    ----------
    response : ndarray of complex, shape (n_samples // 2 + 1,)
        G(jw) / |G(0)| on the rfft frequencies.
    positions : ndarray of int, shape (n_rows,)
        Sample positions kept (every sample ``edge`` or more from either end).
    linear : dict of str to float
        The linear part the filter is made of: ``mass`` [kg], ``b1`` [N s/m], ``k1`` [N/m].
    n_samples : int
        Length of the record the columns span.
    fft_length : int
        Length of the zero-padded FFT (>= n_samples).
    fitted : ndarray of bool, shape (n_samples,), or None
        The samples where the model holds (the others zeroed before the filter, as in
        :func:`compliance_weighted_fit`); None: all.
    """

    response: np.ndarray
    positions: np.ndarray
    linear: dict[str, float]
    n_samples: int
    fft_length: int
    fitted: np.ndarray | None = None

    def __call__(self, columns) -> np.ndarray:
        columns = np.asarray(columns, dtype=float)
        n = self.n_samples
        if columns.shape[0] != n:
            raise InputError(f"columns have {columns.shape[0]} samples, the filter {n}")
        if self.fitted is not None:
            mask = self.fitted if columns.ndim == 1 else self.fitted[:, None]
            columns = np.where(mask, columns, 0.0)
        response = self.response if columns.ndim == 1 else self.response[:, None]
        spectrum = np.fft.rfft(columns, n=self.fft_length, axis=0) * response
        return np.fft.irfft(spectrum, self.fft_length, axis=0)[self.positions]


@dataclass(frozen=True)
class UsedRows:
    """The equation objective's rows: ``rows(columns)`` is ``columns[used]``.

    Attributes
    ----------
    used : ndarray of bool, shape (n_samples,)
        The fitted samples.
    """

    used: np.ndarray

    @property
    def positions(self) -> np.ndarray:
        return np.flatnonzero(self.used)

    def __call__(self, columns) -> np.ndarray:
        return np.asarray(columns, dtype=float)[self.used]


def selection_rows(objective: str, states, target, used, mass: float | None):
    """The rows (and their weighting) the term selection of ``objective`` fits.

    ``equation``: the used samples unfiltered (:class:`UsedRows`); ``displacement``:
    the compliance-filtered samples between the edges (:func:`selection_weighting`).
    """
    if objective == "displacement":
        return selection_weighting(states, target, mass=mass, used=used)
    return UsedRows(np.asarray(used, dtype=bool))


def selection_weighting(
    states, target, *, mass: float | None = None, used: np.ndarray | None = None
) -> ComplianceWeighting:
    """The compliance weighting the term selection of the displacement objective sees.

    The filter is the first pass's of :func:`compliance_weighted_fit` when the terms
    are not known yet: the compliance of a linear M, b1, k1 equation-error fit of the
    same states (M fixed when ``mass`` is given), on the samples between the edges.
    Feeding the filtered design and target to :func:`forcestate.fit.selection.select_terms`
    makes its effect sizes, intervals and cross-validation judge each term by the
    displacement error it removes, as the fit that follows weights it.

    Parameters
    ----------
    states : States
        Estimated states.
    target : array_like, shape (n_samples,)
        The fitted force [N]: F with the mass fitted, F - M x'' with it fixed.
    mass : float, optional
        Fixed mass M [kg]; None when it is fitted.
    used : ndarray of bool, shape (n_samples,), optional
        The samples where the model holds (the others are zeroed before the filter, as in
        :func:`compliance_weighted_fit`); default all.

    Returns
    -------
    ComplianceWeighting
    """
    target = np.asarray(target, dtype=float)
    n = states.n_samples
    edge = max(int(states.settle_samples), n // 200)
    if n - 2 * edge < 16:
        raise InputError(f"{n} samples are too few for the displacement objective")
    fitted = None if used is None else np.asarray(used, dtype=bool)
    keep = np.zeros(n, dtype=bool)  # the linear fit of the filter: fitted samples only
    keep[edge : n - edge] = True if fitted is None else fitted[edge : n - edge]
    linear_states = np.column_stack([states.acceleration, states.velocity, states.displacement])
    values = _auxiliary_linear(linear_states, target, keep, mass is None)
    current_mass = values.get("mass", mass)
    if not current_mass > 0:
        raise InputError(f"the fitted mass is not positive ({current_mass:.4g} kg)")
    from scipy.fft import next_fast_len

    length = next_fast_len(n, real=True)
    omega = 2.0 * np.pi * np.fft.rfftfreq(length, 1.0 / states.sample_rate)
    response = _linear_filter(values, current_mass, omega)
    linear = {"mass": float(current_mass), "b1": float(values["b1"]), "k1": float(values["k1"])}
    return ComplianceWeighting(response, np.arange(edge, n - edge), linear, n, length, fitted)


SELECTION_MIN_EFFECT = 1.0e-4  # proposal floor of the weighted selection (of RMS k1 x)
HOLDOUT_FRACTION = 0.2  # the last 20 % of the estimation record judge the free run
HOLDOUT_TOLERANCE = 0.01  # a set must beat the next smaller one by more than 1 %
HOLDOUT_INITIAL_SAMPLES = 50


def _part(states, stop: int):
    """The states of the samples before ``stop``."""
    cut = {
        name: getattr(states, name)[:stop] for name in ("displacement", "velocity", "acceleration")
    }
    bias = None if states.bias is None else states.bias[:stop]
    return replace(states, **cut, bias=bias, design=None)


def holdout_ladder(selection, min_effect: float) -> tuple:
    """Nested term sets of a selection: its set, then without its weakest move, ...

    The included moves are removed in increasing order of their unique (weighted)
    effect, while that effect is below ``min_effect``: the ladder runs from what the
    proposal floor admitted down to what the default floor would have kept.

    Returns
    -------
    tuple of tuple of str
    """
    effects = []
    for score in selection.scores:
        if score.included and score.evidence is not None:
            effects.append((score.evidence.effect, tuple(score.name.split("+"))))
    sets, current = [tuple(selection.terms)], list(selection.terms)
    for effect, move in sorted(effects):
        if effect >= min_effect or len(current) <= len(move):
            break
        current = [name for name in current if name not in move]
        sets.append(tuple(current))
    return tuple(sets)


def holdout_errors(
    recording, force, states, candidates, *, mass=None, shape=None, used=None
) -> tuple:
    """Free-run RMS error [m] of each candidate set on the estimation record's last part.

    Each set is fitted by :func:`compliance_weighted_fit` on the first 1 - HOLDOUT_FRACTION
    of the samples (shape values held) and simulated, as ``simulate --initial measured``
    does, under the measured force of the rest; a fit or a simulation that fails counts
    as infinite.

    Parameters
    ----------
    recording : Recording
        The estimation record (its force and displacement drive and judge the simulation;
        without a displacement channel, the estimated displacement judges it).
    force : ndarray, shape (n_samples,)
        The force the fit uses (low-passed as spectral states are).
    states : States
        Estimated states of the record.
    candidates : sequence of sequence of str
        Term sets.
    mass : float, optional
        Fixed mass [kg]; fitted when None.
    shape : dict, optional
        Shape values (those a set needs are used).
    used : ndarray of bool, shape (n_samples,), optional
        The samples where the model holds (:func:`compliance_weighted_fit`); default all.

    Returns
    -------
    tuple of float
    """
    from forcestate.freerun import simulate_model
    from forcestate.terms import shape_names

    n = states.n_samples
    stop = round((1.0 - HOLDOUT_FRACTION) * n)
    part = _part(states, stop)
    fitted = None if used is None else np.asarray(used, dtype=bool)[:stop]
    measured = recording.displacement
    if measured is None:  # no displacement channel: the estimated one judges the free run
        measured = states.displacement
    measured = np.asarray(measured, dtype=float)[stop:]
    errors = []
    for names in candidates:
        needed = {k: v for k, v in (shape or {}).items() if k in shape_names(names)}
        try:
            model, _ = compliance_weighted_fit(
                force[:stop], part, names, mass=mass, shape=needed, used=fitted
            )
            sim = simulate_model(
                model,
                recording.force[stop:],
                states.sample_rate,
                initial="measured",
                measured_displacement=measured,
                initial_samples=HOLDOUT_INITIAL_SAMPLES,
            )
            errors.append(float(np.sqrt(np.mean((sim.displacement - measured) ** 2))))
        except InputError:
            errors.append(float("inf"))
    return tuple(errors)


def smallest_within(errors, tolerance: float = HOLDOUT_TOLERANCE) -> int:
    """Index of the last (smallest) set of a ladder whose error is within ``tolerance``
    (relative) of the best: a difference that small does not justify the larger set.
    When no set simulates (every error infinite), the first (the proposal) stands."""
    errors = np.asarray(errors, dtype=float)
    best = float(np.min(errors))
    if not np.isfinite(best):
        return 0
    return int(np.flatnonzero(errors <= (1.0 + tolerance) * best)[-1])


def choose_by_holdout(
    recording, force, states, selection, *, mass=None, shape=None, used=None
) -> dict:
    """The smallest set of :func:`holdout_ladder` whose :func:`holdout_errors` is within
    1 % of the best (:func:`smallest_within`).

    ``shape`` holds shape values given by the user (they override the selection's);
    ``used`` the samples where the model holds (the selection's).

    Returns
    -------
    dict
        ``terms`` (the chosen tuple), ``candidates`` (each set with its hold-out RMS
        error [m]) and ``fraction`` (the hold-out share of the record).
    """
    from forcestate.fit.relevance import DEFAULT_MIN_EFFECT  # scipy.stats: loaded here

    ladder = holdout_ladder(selection, DEFAULT_MIN_EFFECT)
    values = {**selection.shape, **(shape or {})}
    errors = holdout_errors(recording, force, states, ladder, mass=mass, shape=values, used=used)
    best = smallest_within(errors)
    return {
        "terms": ladder[best],
        "candidates": [
            {"terms": list(names), "holdout_rms": {"value": error, "unit": "m"}}
            for names, error in zip(ladder, errors, strict=True)
        ],
        "fraction": HOLDOUT_FRACTION,
    }


def holdout_summary(holdout: dict) -> str:
    """The hold-out table of :func:`choose_by_holdout` as text."""
    share = round(100 * holdout["fraction"])
    lines = [f"size chosen by a free run on the last {share} % of the record (RMS error):"]
    for candidate in holdout["candidates"]:
        mark = "*" if candidate["terms"] == list(holdout["terms"]) else " "
        error = candidate["holdout_rms"]["value"]
        lines.append(f" {mark} {error:11.4g} m  {','.join(candidate['terms'])}")
    return "\n".join(lines)


STICK_SHARE = 0.05  # friction's RMS share of F_T above which its sticks are zeroed


def stick_rows(identification):
    """The samples the displacement objective keeps before its filter (the others zeroed),
    or None for every sample.

    The equation-error fit's samples (``used``: without the friction velocity floor) when
    its friction terms carry more than ``STICK_SHARE`` of the RMS transmitted force on
    them: a joint that sticks, where the model's F_F sign(x') is not the sticking force
    (a noise-free Coulomb joint, friction 9.6 % of F_T, fitted through its sticks gave b1
    14.0 N s/m for 20).  Otherwise every sample: a joint sticks at a reversal while its
    force changes by 2 F_F, so friction of a few percent of the force sticks it for a
    small part of the friction floor, and zeroing the floor's samples at every reversal
    changes the compliance-filtered residual for little gain (the Silverbox's
    `--terms auto` choice, f_f and f_s at 1.3 % of F_T, lost its free-run floor: 0.36 mV
    for 0.30 without extrapolation).
    """
    model, states, used = identification.model, identification.states, identification.used
    friction = [name for name in model.terms if get_term(name).group == Group.FRICTION]
    if not friction or used is None or not np.any(used):
        return None
    state = StateData(states.displacement[used], states.velocity[used], states.sample_rate)
    values = model.values()
    shape = {name: values[name] for name in values if name not in model.terms}
    force = design_matrix(friction, state, shape) @ np.array([values[n] for n in friction])
    transmitted = (
        np.asarray(identification.recording.force)[used]
        - model.mass.value * states.acceleration[used]
    )
    return used if sticks(force, transmitted) else None


def sticks(friction_force: np.ndarray, transmitted_force: np.ndarray) -> bool:
    """Whether a fit's friction force [N] carries more than ``STICK_SHARE`` of the RMS
    transmitted force [N] (both on the fitted samples): a joint whose sticks the
    displacement objective zeroes (:func:`stick_rows`)."""
    rms = float(np.sqrt(np.mean(np.square(transmitted_force))))
    return float(np.sqrt(np.mean(np.square(friction_force)))) > STICK_SHARE * max(rms, 1e-300)


def with_displacement_objective(identification, *, iterations: int = DEFAULT_ITERATIONS):
    """An equation-error identification refitted with the displacement objective.

    The terms, the estimated states, fixed or fitted mass and the shape values of
    ``identification`` are kept; the coefficients (and the mass, when fitted) are
    refitted by :func:`compliance_weighted_fit`; the transmitted force and the map
    are recomputed with the new mass.  The equation-error intervals do not apply to the
    new values and are dropped (a warning says so).

    Parameters
    ----------
    identification : Identification
        The equation-error result (:func:`forcestate.pipeline.identify`).
    iterations : int
        Compliance refits.

    Returns
    -------
    Identification
    """
    from forcestate.forcemap import force_state_map, transmitted_force

    model = identification.model
    states = identification.states
    fit_mass = not model.mass.fixed
    force = identification.recording.force
    cutoff = identification.options.get("spectral_cutoff")
    if states.estimator == "spectral" and cutoff is not None:
        from forcestate.estimation.spectral import spectral_lowpass

        force = spectral_lowpass(force, states.sample_rate, cutoff)
    shape = {n: p.value for n, p in model.parameters.items() if n not in model.terms}
    kept = stick_rows(identification)
    new_model, statistics = compliance_weighted_fit(
        force,
        states,
        model.terms,
        mass=None if fit_mass else model.mass.value,
        shape=shape,
        iterations=iterations,
        used=kept,
    )
    held = {  # the shape values held: given (fixed) or estimated, as the equation stage says
        name: Parameter(name, value, unit_of(name), fixed=model.parameters[name].fixed)
        for name, value in shape.items()
    }
    new_model = replace(new_model, parameters={**new_model.parameters, **held})
    transmitted = transmitted_force(force, states.acceleration, new_model.mass.value)
    used = identification.used
    old_map = identification.force_map
    fmap = force_state_map(
        states.displacement[used],
        states.velocity[used],
        transmitted[used],
        edges=(old_map.displacement_edges, old_map.velocity_edges),
        min_count=old_map.min_count,
    )
    warnings = (  # the negative coefficients of the new model, not of the one refitted
        *without_passivity_warnings(identification.warnings, model),
        "displacement objective: the coefficients minimise the compliance-filtered "
        "residual between the record's edges"
        + (
            ", the samples of the friction velocity floor (sticks) zeroed before the filter"
            if kept is not None
            else " over every sample"
        )
        + "; no intervals are given for them",
        *passivity_warnings(new_model),
    )
    options = {
        **identification.options,
        "objective": "displacement",
        "objective_iterations": int(iterations),
    }
    return replace(
        identification,
        model=new_model,
        fit=statistics,
        transmitted_force=transmitted,
        force_map=fmap,
        options=options,
        warnings=warnings,
        uncertainty=None,
        analysis=None,
    )
