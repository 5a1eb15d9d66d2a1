"""Fig. 10 of the paper (progressive reconstruction) and the stiffness and damping curves."""

from __future__ import annotations

import numpy as np

from forcestate.plots._data import display_map, group_forces, has_memory, prime_step, settled
from forcestate.plots._style import (
    GROUP_COLOURS,
    MEASURED_COLOUR,
    engineering_scale,
    label,
    new_figure,
)
from forcestate.terms import TERMS, Group


def _stages(identification, order: str) -> list:
    """Cumulative reconstruction stages: (title, force on all samples, colour)."""
    model, states = identification.model, identification.states
    forces = group_forces(model, states.displacement, states.velocity, states.sample_rate)
    stages, total, names = [], np.zeros(states.n_samples), []
    if order == "group":
        steps = []
        for group, force in forces.items():
            members = [n for n in model.terms if TERMS[n].group == group]
            steps.append((group, members, force))
        # the preload is an offset: it joins the first other family
        if len(steps) > 1 and steps[0][0] == Group.PRELOAD:
            first = steps.pop(0)
            g, members, force = steps[0]
            steps[0] = (g, first[1] + members, first[2] + force)
    elif order == "importance":
        steps = []
        for name in model.terms:
            single = {n: p for n, p in model.parameters.items() if n == name or n not in TERMS}
            force = type(model)(model.mass, single, (name,)).transmitted_force(
                states.displacement, states.velocity, states.sample_rate
            )
            steps.append((TERMS[name].group, [name], force))
        keep = settled(identification)
        steps.sort(key=lambda s: -float(np.sqrt(np.mean(s[2][keep] ** 2))))
    else:
        from forcestate.errors import InputError

        raise InputError(f"order must be 'group' or 'importance', got '{order}'")
    for group, members, force in steps:
        total = total + force
        names += members
        prefix = "" if len(stages) == 0 else "+ "
        stages.append((f"{prefix}{Group(group).value}: {', '.join(members)}", total, group))
    return stages


def reconstruction(identification, *, order: str = "group", max_points: int = 20000):
    """Force-displacement projection, measured and rebuilt term family by family (Fig. 10).

    Parameters
    ----------
    identification : Identification
        Result of :func:`forcestate.pipeline.identify`.
    order : {"group", "importance"}
        ``"group"`` adds the families in the paper's order (springs, friction,
        damping, memory; see :class:`~forcestate.terms.Group`); ``"importance"``
        adds single terms by decreasing RMS force.
    max_points : int
        Longest line drawn per panel (the settled samples are decimated to it, every k-th
        with k the least prime >= their count / max_points: no period aliased).

    Returns
    -------
    matplotlib.figure.Figure
        First panel: the measured F_T against x.  Each further panel: the
        measured projection (grey) and the reconstruction with the terms so far,
        with the RMS of what is still unexplained.
    """
    keep = np.flatnonzero(settled(identification))
    step = prime_step(-(-keep.size // max_points))  # no aliasing of whole-sample periods
    keep = keep[::step]
    x = identification.states.displacement[keep]
    measured = identification.transmitted_force[keep]
    stages = _stages(identification, order)
    fitted = identification.used
    sx, ux = engineering_scale(x, "m")
    n = len(stages) + 1
    cols = min(n, 4) if n != 5 else 3
    rows = int(np.ceil(n / cols))
    fig = new_figure((3.6 * cols, 3.3 * rows + 0.4))
    axes = np.atleast_1d(fig.subplots(rows, cols, sharex=True, sharey=True)).ravel()
    axes[0].plot(sx * x, measured, color=MEASURED_COLOUR, linewidth=0.5)
    axes[0].set_title("measured")
    for ax, (title, force, group) in zip(axes[1:], stages, strict=False):
        ax.plot(sx * x, measured, color="#c8c8c8", linewidth=0.8, label="measured")
        ax.plot(
            sx * x,
            force[keep],
            color=GROUP_COLOURS[Group(group)],
            linewidth=0.5,
            label="reconstructed",
        )
        rms = float(np.sqrt(np.mean((identification.transmitted_force - force)[fitted] ** 2)))
        ax.set_title(title, fontsize=9)
        ax.text(
            0.03,
            0.95,
            f"RMS residual {rms:.3g} N\n(on the fitted samples)",
            transform=ax.transAxes,
            va="top",
            fontsize=8,
        )
    for ax in axes[n:]:
        ax.set_visible(False)
    for ax in axes[:n]:
        ax.grid(alpha=0.3)
    for ax in axes[(rows - 1) * cols :]:
        ax.set_xlabel(label("displacement x", ux))
    for ax in axes[::cols]:
        ax.set_ylabel(label("F_T", "N"))
    if n > 1:
        axes[1].legend(loc="lower right", fontsize=8)
    fig.suptitle("Force-displacement projection: measured and reconstructed term by term")
    return fig


def _cell(edges, k: int, scale: float) -> str:
    return f"[{scale * edges[k]:.2g}, {scale * edges[k + 1]:.2g}]"


def _nearest_slices(centres, count: int = 2) -> list:
    """Indices of the slice nearest zero on each side (or the single nearest one)."""
    below = np.flatnonzero(centres < 0)
    above = np.flatnonzero(centres >= 0)
    out = []
    if below.size:
        out.append(int(below[-1]))
    if above.size:
        out.append(int(above[0]))
    return out[:count]


def _slice_panel(ax, fmap, model, *, along_x: bool) -> None:
    """One panel of :func:`stiffness_damping_curves`: the map's mean F_T [N] along x in the
    two velocity columns nearest x' = 0 (``along_x``), or along x' in the two displacement
    rows nearest x = 0, with the model there and the groups of terms it shows alone."""
    sx, ux = engineering_scale(fmap.displacement_edges, "m")
    sv, uv = engineering_scale(fmap.velocity_edges, "m/s")
    xc, vc = fmap.displacement_centres, fmap.velocity_centres
    if along_x:
        centres, scale, unit, n_fine = xc, sx, ux, 400
        other, other_name, other_edges = vc, "x'", fmap.velocity_edges
        other_scale, other_unit = sv, uv
        groups, axis = (Group.PRELOAD, Group.STIFFNESS), "displacement x"
        title = "stiffness: slices near zero velocity"
    else:
        centres, scale, unit, n_fine = vc, sv, uv, 401
        other, other_name, other_edges = xc, "x", fmap.displacement_edges
        other_scale, other_unit = sx, ux
        groups, axis = (Group.FRICTION, Group.DAMPING), "velocity x'"
        title = "damping: slices near zero displacement"
    fine = np.linspace(centres[0], centres[-1], n_fine)
    for k, j in enumerate(_nearest_slices(other)):
        mean = fmap.mean[:, j] if along_x else fmap.mean[j, :]
        std = fmap.std[:, j] if along_x else fmap.std[j, :]
        ax.errorbar(
            scale * centres,
            mean,
            yerr=std,
            fmt=("o", "s")[k],
            ms=4,
            capsize=2,
            color=MEASURED_COLOUR,
            mfc="white" if k else MEASURED_COLOUR,
            label=f"map, {other_name} in {_cell(other_edges, j, other_scale)} {other_unit}",
        )
        at = np.full_like(fine, other[j])
        total = model.transmitted_force(fine, at) if along_x else model.transmitted_force(at, fine)
        ax.plot(
            scale * fine,
            total,
            color="k",
            linewidth=1.0,
            linestyle="-" if k else "--",
            label=f"model at {other_name} = {other_scale * other[j]:.2g} {other_unit}",
        )
    zero = np.zeros_like(fine)
    parts = group_forces(model, fine, zero) if along_x else group_forces(model, zero, fine)
    for group in groups:
        if group in parts:
            ax.plot(
                scale * fine,
                parts[group],
                color=GROUP_COLOURS[group],
                linewidth=2.0,
                alpha=0.8,
                label=f"{group.value} terms alone",
            )
    ax.set_xlabel(label(axis, unit))
    ax.set_ylabel(label("F_T", "N"))
    ax.set_title(title)


def stiffness_damping_curves(identification):
    """Slices of the map near zero velocity (stiffness) and zero displacement (damping).

    Parameters
    ----------
    identification : Identification
        Result of :func:`forcestate.pipeline.identify`.

    Returns
    -------
    matplotlib.figure.Figure
        Left: mean F_T against x in the velocity columns either side of x' = 0,
        with the model at the same velocity and its stiffness part alone.  Right:
        mean F_T against x' in the displacement rows either side of x = 0, with the
        model and its damping (and friction) parts.  Error bars: the cell's
        standard deviation of F_T.
    """
    fmap = display_map(identification)
    model = identification.model
    if has_memory(model):  # a memory force has no value at a fixed state: curves without it
        kept = tuple(n for n in model.terms if TERMS[n].group != Group.MEMORY)
        parameters = {n: p for n, p in model.parameters.items() if n in kept or n not in TERMS}
        model = type(model)(model.mass, {k: v for k, v in parameters.items() if k != "p"}, kept)
    fig = new_figure((11.0, 4.5))
    left, right = fig.subplots(1, 2)
    _slice_panel(left, fmap, model, along_x=True)
    _slice_panel(right, fmap, model, along_x=False)
    for ax in (left, right):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    return fig
