"""Time histories (Fig. 3 of the paper) and the state-space trajectory over the map grid."""

from __future__ import annotations

import numpy as np

from forcestate.plots._data import display_map, settled
from forcestate.plots._style import MEASURED_COLOUR, engineering_scale, label, new_figure

_LINE = 0.6


def time_histories(identification, *, title: str = "Excitation and response"):
    """Applied force, displacement and estimated velocity against time.

    Parameters
    ----------
    identification : Identification
        Result of :func:`forcestate.pipeline.identify`.
    title : str
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
        Three stacked panels sharing the time axis; the estimator's start-up
        transient (left out of the fit) is shaded.
    """
    recording, states = identification.recording, identification.states
    time = recording.time
    displacement = recording.displacement
    if displacement is None:
        displacement = states.displacement
    rows = [
        ("applied force F", recording.force, "N", "measured"),
        (
            "displacement x",
            displacement,
            "m",
            "measured" if recording.displacement is not None else f"estimated ({states.estimator})",
        ),
        ("velocity x'", states.velocity, "m/s", f"estimated ({states.estimator})"),
    ]
    fig = new_figure((9.0, 6.4))
    axes = fig.subplots(3, 1, sharex=True)
    keep = settled(identification)
    shade = 0 < np.argmax(keep) and np.argmax(keep) > 0.002 * keep.size
    for ax, (quantity, values, unit, source) in zip(axes, rows, strict=True):
        factor, shown = engineering_scale(values, unit)
        ax.plot(time, factor * values, color=MEASURED_COLOUR, linewidth=_LINE)
        ax.set_ylabel(label(quantity, shown))
        ax.text(0.995, 0.95, source, transform=ax.transAxes, ha="right", va="top", fontsize=8)
        ax.grid(alpha=0.3)
        if shade:
            ax.axvspan(
                time[0],
                time[np.argmax(keep)] if keep.any() else time[-1],
                color="#f0c0c0",
                alpha=0.5,
                linewidth=0,
            )
    axes[-1].set_xlabel(label("time t", "s"))
    axes[-1].set_xlim(time[0], time[-1])
    fig.suptitle(title + ("  (shaded: estimator start-up, not fitted)" if shade else ""))
    return fig


def state_trajectory(identification, *, title: str = "State-space trajectory"):
    """The (x, x') trajectory, the spiral of the modulated sine, over the map grid.

    Parameters
    ----------
    identification : Identification
        Result of :func:`forcestate.pipeline.identify`.
    title : str
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
        Settled samples as a line coloured by time, grid lines of the map, and
        holes shaded.
    """
    states, fmap = identification.states, display_map(identification)
    keep = settled(identification)
    sx, ux = engineering_scale(fmap.displacement_edges, "m")
    sv, uv = engineering_scale(fmap.velocity_edges, "m/s")
    fig = new_figure((6.8, 5.4))
    ax = fig.add_subplot()
    holes = np.where(fmap.holes, 1.0, np.nan)
    ax.pcolormesh(
        sx * fmap.displacement_edges,
        sv * fmap.velocity_edges,
        np.ma.masked_invalid(holes).T,
        cmap="Greys",
        vmin=0.0,
        vmax=4.0,
        shading="flat",
    )
    for edge in sx * fmap.displacement_edges:
        ax.axvline(edge, color="#b0b0b0", linewidth=0.4)
    for edge in sv * fmap.velocity_edges:
        ax.axhline(edge, color="#b0b0b0", linewidth=0.4)
    time = identification.recording.time
    points = ax.scatter(
        sx * states.displacement[keep],
        sv * states.velocity[keep],
        c=time[keep],
        s=0.6,
        cmap="plasma",
        rasterized=True,
    )
    fig.colorbar(points, ax=ax, label=label("time t", "s"))
    ax.set_xlabel(label("displacement x", ux))
    ax.set_ylabel(label("velocity x'", uv))
    ax.set_xlim(sx * fmap.displacement_edges[0], sx * fmap.displacement_edges[-1])
    ax.set_ylim(sv * fmap.velocity_edges[0], sv * fmap.velocity_edges[-1])
    ax.set_title(f"{title} (grey cells: holes, < {fmap.min_count} samples)")
    return fig
