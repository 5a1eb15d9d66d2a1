"""Numbers the figures share: the settled samples, the full map, per-group forces."""

from __future__ import annotations

import math

import numpy as np

from forcestate.errors import InputError
from forcestate.forcemap import ForceStateMap, force_state_map
from forcestate.terms import SHAPE_PARAMETERS, TERMS, Group, StateData, evaluate


def settled(identification) -> np.ndarray:
    """Samples past the estimator's transients (:meth:`States.valid_mask`); of a streamed
    result's display sample, its own settled samples
    (:class:`forcestate.stream.display.DisplayIdentification`)."""
    kept = getattr(identification, "settled_mask", None)
    return identification.states.valid_mask() if kept is None else kept


def sample_note(identification) -> str:
    """A caption's note on a streamed result's display sample (one sample in k of the
    record), else ""."""
    every = getattr(identification, "sample_every", 1)
    if every <= 1:
        return ""
    n = identification.record_samples
    return f" One sample in {every} of the record's {n} is shown (every {every}-th)."


def prime_step(least: int) -> int:
    """The least prime >= ``least`` (1 for ``least`` <= 1): a decimation step that keeps
    every phase of a signal with a whole number of samples a period it does not divide
    (a step sharing a factor with the period keeps only some phases)."""
    if least <= 1:
        return 1
    step = max(int(least), 2)
    while any(step % d == 0 for d in range(2, math.isqrt(step) + 1)):
        step += 1
    return step


def display_map(identification) -> ForceStateMap:
    """The map of every settled sample on the identification's grid.

    The identification's own map leaves out the samples near zero velocity when a
    friction term is fitted; for looking at the data (the friction step) every
    settled sample is binned, on the same grid and with the same hole threshold.
    A streamed result's display sample gives the map it summed over every settled sample
    of the record (:func:`forcestate.stream.display.display_sample`): the decimated
    sample is not re-binned (that would open false holes).  A streamed result without
    one (no per-sample states) shows its fit's map.
    """
    full = getattr(identification, "full_display_map", None)
    if full is not None:
        return full
    fmap = identification.force_map
    if identification.transmitted_force is None:
        return fmap
    keep = settled(identification)
    states = identification.states
    return force_state_map(
        states.displacement[keep],
        states.velocity[keep],
        identification.transmitted_force[keep],
        edges=(fmap.displacement_edges, fmap.velocity_edges),
        min_count=fmap.min_count,
    )


def shape_values(model) -> dict:
    return {n: p.value for n, p in model.parameters.items() if n in SHAPE_PARAMETERS}


def group_forces(model, displacement, velocity, sample_rate=None) -> dict:
    """Transmitted force of each term family of a model [N], in Group order.

    Returns
    -------
    dict of Group to ndarray
        Only the families present in the model.
    """
    shape = shape_values(model)
    state = StateData(np.asarray(displacement, float), np.asarray(velocity, float), sample_rate)
    out = {}
    for group in Group:
        names = [n for n in model.terms if TERMS[n].group == group]
        if names:
            coefficients = {n: model.parameters[n].value for n in names}
            out[group] = evaluate({**coefficients, **shape}, state)
    return out


def model_on_grid(model, fmap: ForceStateMap, sample_rate=None) -> np.ndarray:
    """The model's F_T [N] at the cell centres of a map, shape (n_x, n_v)."""
    if any(TERMS[n].group == Group.MEMORY for n in model.terms):
        raise InputError("a model with memory has no single force-state surface")
    xc, vc = np.meshgrid(fmap.displacement_centres, fmap.velocity_centres, indexing="ij")
    force = model.transmitted_force(xc.ravel(), vc.ravel(), sample_rate)
    return force.reshape(xc.shape)


def has_memory(model) -> bool:
    return any(TERMS[n].group == Group.MEMORY for n in model.terms)
