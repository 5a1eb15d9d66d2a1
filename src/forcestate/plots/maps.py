"""The force-state map: 3-D surface, coloured map with sample counts, model and residual."""

from __future__ import annotations

import numpy as np
from matplotlib.colors import LogNorm, Normalize
from matplotlib.ticker import MaxNLocator

from forcestate.forcemap import ForceStateMap, force_state_map
from forcestate.plots._data import display_map, has_memory, model_on_grid, settled
from forcestate.plots._style import (
    COUNT_CMAP,
    MAP_CMAP,
    RESIDUAL_CMAP,
    engineering_scale,
    label,
    new_figure,
)

HOLE_COLOUR = "#d9d9d9"


def _axes_scales(fmap: ForceStateMap) -> tuple:
    sx, ux = engineering_scale(fmap.displacement_edges, "m")
    sv, uv = engineering_scale(fmap.velocity_edges, "m/s")
    return sx, ux, sv, uv


def _draw_surface(ax, fmap, values, norm, title):
    sx, ux, sv, uv = _axes_scales(fmap)
    xc, vc = np.meshgrid(sx * fmap.displacement_centres, sv * fmap.velocity_centres, indexing="ij")
    surface = ax.plot_surface(
        xc, vc, values, cmap=MAP_CMAP, norm=norm, linewidth=0.2, edgecolor="k", alpha=0.95
    )
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(MaxNLocator(5))
    ax.set_xlabel(label("displacement x", ux), labelpad=6)
    ax.set_ylabel(label("velocity x'", uv), labelpad=6)
    ax.zaxis.set_rotate_label(False)
    ax.set_zlabel(label("F_T", "N"), labelpad=6, rotation=90)
    ax.set_zlim(norm.vmin, norm.vmax)
    # seen from negative x and x': the face of a surface rising with x and x' is in view
    ax.view_init(elev=30, azim=-120)
    ax.set_title(title)
    ax.set_box_aspect(None, zoom=0.9)
    return surface


def _norm_of(*arrays) -> Normalize:
    finite = np.concatenate([a[np.isfinite(a)].ravel() for a in arrays])
    if finite.size == 0:
        return Normalize(-1.0, 1.0)
    lo, hi = float(finite.min()), float(finite.max())
    if hi == lo:
        lo, hi = lo - 1.0, hi + 1.0
    return Normalize(lo, hi)


def map_surface(fmap: ForceStateMap, *, title: str = "Force-state map"):
    """The mean transmitted force per cell as a surface over (x, x').

    Holes (cells with fewer than ``fmap.min_count`` samples) are NaN and stay open:
    nothing is interpolated into them.

    Parameters
    ----------
    fmap : ForceStateMap
        The binned transmitted force.
    title : str
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = new_figure((6.4, 5.2))
    ax = fig.add_subplot(projection="3d")
    mean = fmap.mean
    norm = _norm_of(mean)
    surface = _draw_surface(ax, fmap, mean, norm, title)
    fig.colorbar(surface, ax=ax, shrink=0.55, pad=0.02, label=label("mean F_T", "N"))
    n_holes = int(fmap.holes.sum())
    fig.text(
        0.01,
        0.01,
        f"{fmap.count.shape[0]} x {fmap.count.shape[1]} cells; {n_holes} holes "
        f"(< {fmap.min_count} samples) left open",
        fontsize=8,
    )
    return fig


def _image(ax, fmap, values, cmap, norm):
    sx, ux, sv, uv = _axes_scales(fmap)
    ax.set_facecolor(HOLE_COLOUR)
    mesh = ax.pcolormesh(
        sx * fmap.displacement_edges,
        sv * fmap.velocity_edges,
        np.ma.masked_invalid(values).T,
        cmap=cmap,
        norm=norm,
        shading="flat",
    )
    ax.set_xlabel(label("displacement x", ux))
    ax.set_ylabel(label("velocity x'", uv))
    return mesh


def map_image(fmap: ForceStateMap, *, title: str = "Force-state map"):
    """The map as a coloured (x, x') image beside the sample count of each cell.

    Parameters
    ----------
    fmap : ForceStateMap
        The binned transmitted force.
    title : str
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
        Left: mean F_T [N], holes grey.  Right: samples per cell (log scale).
    """
    fig = new_figure((10.0, 4.4))
    left, right = fig.subplots(1, 2)
    mean = fmap.mean
    mesh = _image(left, fmap, mean, MAP_CMAP, _norm_of(mean))
    fig.colorbar(mesh, ax=left, label=label("mean F_T", "N"))
    left.set_title("mean transmitted force (grey: hole)")
    counts = np.where(fmap.count > 0, fmap.count, np.nan).astype(float)
    top = max(float(np.nanmax(counts)) if np.isfinite(counts).any() else 1.0, 2.0)
    mesh = _image(right, fmap, counts, COUNT_CMAP, LogNorm(1.0, top))
    right.set_facecolor("white")
    fig.colorbar(mesh, ax=right, label="samples per cell")
    holes = np.where(fmap.holes, 1.0, np.nan)
    sx, _, sv, _ = _axes_scales(fmap)
    right.pcolormesh(
        sx * fmap.displacement_edges,
        sv * fmap.velocity_edges,
        np.ma.masked_invalid(holes).T,
        hatch="///",
        alpha=0.0,
        shading="flat",
    )
    right.set_title(f"samples per cell (hatched: < {fmap.min_count}, a hole)")
    fig.suptitle(title)
    return fig


def residual_map(identification) -> ForceStateMap:
    """Per-cell mean of the sample residual F_T - F_T,model on the display grid (a
    streamed result's display sample: summed over every settled sample of the record)."""
    full = getattr(identification, "full_residual_map", None)
    if full is not None:
        return full
    keep = settled(identification)
    states = identification.states
    residual = identification.transmitted_force - identification.model_transmitted_force()
    fmap = identification.force_map
    return force_state_map(
        states.displacement[keep],
        states.velocity[keep],
        residual[keep],
        edges=(fmap.displacement_edges, fmap.velocity_edges),
        min_count=fmap.min_count,
    )


def map_comparison(identification, *, title: str | None = None):
    """Measured map, the fitted model's surface and the residual map side by side.

    Parameters
    ----------
    identification : Identification
        Result of :func:`forcestate.pipeline.identify`.
    title : str, optional
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
        Measured and model surfaces share one colour scale; the residual (per-cell
        mean of the sample residuals) has its own symmetric scale.  A memory model
        has no single surface: its panel shows the per-cell mean of the model's
        force on the samples instead.
    """
    measured = display_map(identification)
    if has_memory(identification.model):
        keep = settled(identification)
        states = identification.states
        model_values = force_state_map(
            states.displacement[keep],
            states.velocity[keep],
            identification.model_transmitted_force()[keep],
            edges=(measured.displacement_edges, measured.velocity_edges),
            min_count=measured.min_count,
        ).mean
    else:
        model_values = model_on_grid(identification.model, measured)
        model_values = np.where(measured.holes, np.nan, model_values)
    fig = new_figure((15.5, 5.2))
    norm = _norm_of(measured.mean, model_values)
    ax1 = fig.add_subplot(1, 3, 1, projection="3d")
    surface = _draw_surface(ax1, measured, measured.mean, norm, "measured")
    ax2 = fig.add_subplot(1, 3, 2, projection="3d")
    _draw_surface(ax2, measured, model_values, norm, "fitted model")
    fig.colorbar(surface, ax=ax2, shrink=0.6, pad=0.02, label=label("F_T", "N"))
    ax3 = fig.add_subplot(1, 3, 3)
    res = residual_map(identification).mean
    finite = np.abs(res[np.isfinite(res)])
    bound = float(finite.max()) if finite.size else 1.0
    mesh = _image(ax3, measured, res, RESIDUAL_CMAP, Normalize(-bound, bound))
    fig.colorbar(mesh, ax=ax3, label=label("measured - model", "N"))
    ax3.set_title("residual (grey: hole)")
    fig.suptitle(title or "Measured map, fitted model and residual")
    return fig
