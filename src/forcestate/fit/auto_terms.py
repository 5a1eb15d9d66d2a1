"""The term-selection step of an identification (``terms="auto"``): the candidate library
judged on the rows the objective fits (:func:`select_on_rows`, called by
:func:`forcestate.pipeline.identify`; the rule itself is :mod:`forcestate.fit.selection`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np

from forcestate.errors import InputError
from forcestate.fit.linear import breakaway_samples, fit_linear
from forcestate.fit.objective import SELECTION_MIN_EFFECT, selection_rows, sticks
from forcestate.fit.problem import FitData, stick_builder
from forcestate.fit.separable import ShapeRange
from forcestate.terms import Group, StateData, design_matrix, get_term

if TYPE_CHECKING:  # selection imports scipy: loaded when terms="auto" runs
    from forcestate.fit.selection import Selection

__all__ = ["select_on_rows", "selection_stick_rows"]


def select_on_rows(
    data: FitData,
    ranges: Mapping[str, ShapeRange],
    *,
    library: Sequence[str],
    shape: Mapping[str, float],
    fit_on: str,
    objective: str,
    fixed_mass: float | None,
    mass_uncertainty: float,
    kept: np.ndarray | None = None,
) -> Selection:
    """The terms chosen from the candidate library (``terms="auto"``).

    ``kept``: the samples the displacement objective keeps before its filter (the others
    zeroed; :func:`selection_stick_rows`), None for every sample.

    Equation objective: selected on the unfiltered rows (the low-pass that keeps the
    fitted mass free of the accelerometer noise also spreads the force of the unfitted
    sticking samples, which no friction column describes, into the fitted ones).
    Displacement objective: on the compliance-weighted rows (:mod:`forcestate.fit.objective`).
    """
    from forcestate.fit.selection import select_terms, stick_velocity_scale

    if fit_on == "map":
        raise InputError("terms='auto' fits on samples; use fit_on='samples'")
    states, used, target = data.states, data.used, data.target
    acceleration, fit_mass = states.acceleration, fixed_mass is None
    mass_force = None if fit_mass else mass_uncertainty * fixed_mass * acceleration
    if objective == "displacement":  # the compliance-weighted rows: not pointwise
        state = StateData(states.displacement, states.velocity, states.sample_rate)
        rows = selection_rows("displacement", states, target, kept, fixed_mass)
        selection = select_terms(
            lambda ns, sh: rows(design_matrix(ns, state, {**sh, **shape})),
            rows(target),
            ranges,
            library=library,
            extra_column=rows(acceleration) if fit_mass else None,
            row_index=rows.positions,
            mass_force=None if mass_force is None else rows(mass_force),
            min_effect=SELECTION_MIN_EFFECT,
            shape=shape,
        )
    else:
        stick, direction = breakaway_samples(
            states.velocity, used, stick_velocity_scale(states.velocity, used, states.velocity_std)
        )
        stick_rows = (stick_builder(states, stick, direction, shape), target[stick], stick)
        if fit_mass:  # the mass column on the breakaway rows (x'' there is about 0)
            stick_rows = (*stick_rows, acceleration[stick])
        # no memory term is a candidate on one record: the columns need only the used rows
        used_x, used_v = states.displacement[used], states.velocity[used]

        def build_selection(ns, sh, rows=slice(None)):
            part = StateData(used_x[rows], used_v[rows], states.sample_rate)
            return design_matrix(ns, part, {**sh, **shape})

        selection = select_terms(
            build_selection,
            target[used],
            ranges,
            library=library,
            extra_column=acceleration[used] if fit_mass else None,
            stick_rows=stick_rows,
            row_index=np.flatnonzero(used),
            mass_force=None if mass_force is None else mass_force[used],
            pointwise=True,
            shape=shape,
        )
    if not selection.terms:
        raise InputError("term selection found no term that explains the force")
    return selection


def selection_stick_rows(
    data: FitData,
    ranges: Mapping[str, ShapeRange],
    *,
    library: Sequence[str],
    shape: Mapping[str, float],
    fixed_mass: float | None,
    mass_uncertainty: float,
) -> np.ndarray | None:
    """The samples the displacement objective's selection keeps before its filter:
    ``data.used`` (the friction velocity floor left out) when the equation-error
    selection's friction terms carry more than the objective's stick share of F_T
    (:func:`forcestate.fit.objective.sticks`: a joint that sticks), else None (every
    sample).  Decided once, before the candidates are judged, so every candidate of the
    selection and of its hold-out ladder sees the same rows: zeroing the floor for a
    joint without friction made the Silverbox's choice b_db, g and asymmetric friction;
    not zeroing it for a Coulomb joint chose b3, b_db and g in place of f_f.
    """
    choice = select_on_rows(
        data,
        ranges,
        library=library,
        shape=shape,
        fit_on="samples",
        objective="equation",
        fixed_mass=fixed_mass,
        mass_uncertainty=mass_uncertainty,
    )
    friction = [name for name in choice.terms if get_term(name).group == Group.FRICTION]
    if not friction:
        return None
    states, used = data.states, data.used
    state = StateData(states.displacement[used], states.velocity[used], states.sample_rate)
    design = design_matrix(choice.terms, state, {**choice.shape, **shape})
    labels = list(choice.terms)
    if fixed_mass is None:  # the target is the applied force: the mass a column
        design = np.column_stack([design, states.acceleration[used]])
        labels.append("mass")
    coefficients = fit_linear(design, data.target[used], labels).coefficients
    values = dict(zip(labels, coefficients, strict=True))
    force = design[:, [labels.index(name) for name in friction]] @ np.array(
        [values[name] for name in friction]
    )
    transmitted = data.target[used] - (
        values["mass"] * states.acceleration[used] if fixed_mass is None else 0.0
    )
    return used if sticks(force, transmitted) else None
