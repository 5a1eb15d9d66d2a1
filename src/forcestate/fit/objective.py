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
samples, so this fit uses every sample between the edges: the friction mask
(``sign_velocity_fraction``) applies to the equation-error stage (term selection, shape
search) only.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from forcestate.errors import InputError
from forcestate.fit.linear import fit_linear
from forcestate.model import IdentifiedModel, Parameter
from forcestate.terms import StateData, design_matrix, parse_terms, unit_of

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
    omega = 2.0 * np.pi * np.fft.rfftfreq(n, 1.0 / rate)
    spectra = np.fft.rfft(np.column_stack([design, target]), axis=0)
    linear_states = np.column_stack([states.acceleration, states.velocity, states.displacement])
    values = dict(
        zip(columns, fit_linear(design[keep], target[keep], columns).coefficients, strict=True)
    )
    if not {"k1", "b1"} <= set(names):
        values = {**_auxiliary_linear(linear_states, target, keep, fit_mass), **values}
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
    new_model, statistics = compliance_weighted_fit(
        force,
        states,
        model.terms,
        mass=None if fit_mass else model.mass.value,
        shape=shape,
        iterations=iterations,
    )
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
    warnings = (
        *identification.warnings,
        "displacement objective: the coefficients minimise the compliance-filtered "
        "residual; no intervals are given for them",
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
