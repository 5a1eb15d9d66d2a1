"""Figures of an identification; each function returns a :class:`matplotlib.figure.Figure`.

All figures are built with matplotlib's object API, so they need no display and
leave pyplot and the global rcParams alone.  Colours are per term family
(:data:`GROUP_COLOURS`), the same in every figure.

=============================  =====================================================
function                       what it shows
=============================  =====================================================
:func:`map_surface`            force-state map as a 3-D surface, holes left open
:func:`map_image`              the map as a coloured image and the samples per cell
:func:`map_comparison`         measured map, fitted model surface, residual map
:func:`time_histories`         applied force, displacement, velocity (Fig. 3)
:func:`state_trajectory`       the (x, x') spiral over the map grid
:func:`reconstruction`         force-displacement projection rebuilt term by term
                               (Fig. 10)
:func:`stiffness_damping_curves` map slices near x' = 0 and x = 0 with the model
:func:`effective_properties`   multi-test k_eff, b_eff against frequency, amplitude
=============================  =====================================================
"""

from __future__ import annotations

import io
from pathlib import Path

from forcestate.errors import InputError
from forcestate.plots._data import display_map, has_memory, sample_note
from forcestate.plots._style import GROUP_COLOURS, group_colour, term_colour
from forcestate.plots.histories import state_trajectory, time_histories
from forcestate.plots.maps import map_comparison, map_image, map_surface, residual_map
from forcestate.plots.memory import effective_properties
from forcestate.plots.reconstruction import reconstruction, stiffness_damping_curves

FORMATS = ("png", "svg", "pdf")

__all__ = [
    "FORMATS",
    "GROUP_COLOURS",
    "display_map",
    "effective_properties",
    "figure_bytes",
    "group_colour",
    "identification_figures",
    "map_comparison",
    "map_image",
    "map_surface",
    "reconstruction",
    "residual_map",
    "save_figures",
    "state_trajectory",
    "stiffness_damping_curves",
    "term_colour",
    "time_histories",
]


def identification_figures(identification) -> dict:
    """Every figure of one identification, by file stem, in reading order.

    Parameters
    ----------
    identification : Identification
        Result of :func:`forcestate.pipeline.identify`.

    Returns
    -------
    dict of str to (str, Figure)
        Stem -> (caption, figure).
    """
    shown = display_map(identification)
    sampled = sample_note(identification)  # streamed: the states are every k-th sample
    whole = " Binned over every sample of the record." if sampled else ""
    figures = {
        "time_histories": (
            "Applied force, measured displacement and estimated velocity (cf. Fig. 3)." + sampled,
            time_histories(identification),
        ),
        "state_trajectory": (
            "State-space trajectory over the map grid; grey cells are holes."
            + sampled
            + (" The holes are those of every sample." if sampled else ""),
            state_trajectory(identification),
        ),
        "map_surface": (
            "Force-state map of every settled sample; holes are left open." + whole,
            map_surface(shown),
        ),
        "map_image": (
            "The map seen from above and the samples per cell." + whole,
            map_image(shown),
        ),
        "map_comparison": (
            "Measured map, the fitted model's surface and the residual map." + whole,
            map_comparison(identification),
        ),
        "reconstruction": (
            "Force-displacement projection rebuilt family by family (cf. Fig. 10)."
            + (sampled and sampled[:-1] + "; its RMS residuals are of those samples."),
            reconstruction(identification),
        ),
    }
    if not has_memory(identification.model):  # a memory term has no curve in (x, x') alone
        figures["stiffness_damping"] = (
            "Stiffness and damping curves: map slices with the fitted terms." + whole,
            stiffness_damping_curves(identification),
        )
    return figures


def figure_bytes(figure, fmt: str = "png", *, dpi: int = 110) -> bytes:
    """The figure rendered to ``png``, ``svg`` or ``pdf`` bytes."""
    if fmt not in FORMATS:
        raise InputError(f"plot format must be one of {', '.join(FORMATS)}, got '{fmt}'")
    buffer = io.BytesIO()
    figure.savefig(buffer, format=fmt, dpi=dpi, metadata=_metadata(fmt))
    return buffer.getvalue()


def _metadata(fmt: str) -> dict:
    # reproducible files: no creation date
    if fmt == "png":
        return {"Software": None}
    if fmt == "svg":
        return {"Date": None}
    return {"CreationDate": None}


def save_figures(figures: dict, folder, formats=("png",), *, dpi: int = 110) -> list:
    """Write figures atomically as ``folder/<stem>.<format>``.

    Parameters
    ----------
    figures : dict of str to Figure or (caption, Figure)
        By file stem.
    folder : path
        Output folder; created when missing.
    formats : iterable of str
        Any of ``png``, ``svg``, ``pdf``.
    dpi : int
        Resolution of raster output.

    Returns
    -------
    list of Path
        The files written.
    """
    from forcestate.io.atomic import atomic_write_bytes, ensure_folder

    formats = tuple(dict.fromkeys(formats))
    for fmt in formats:
        if fmt not in FORMATS:
            raise InputError(f"plot format must be one of {', '.join(FORMATS)}, got '{fmt}'")
    folder = Path(folder)
    ensure_folder(folder)
    written = []
    for stem, item in figures.items():
        figure = item[1] if isinstance(item, tuple) else item
        for fmt in formats:
            path = folder / f"{stem}.{fmt}"
            written.append(atomic_write_bytes(path, figure_bytes(figure, fmt, dpi=dpi)))
    return written
