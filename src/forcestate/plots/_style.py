"""Shared look of every figure: colours per term group, SI prefixes, figure creation.

Nothing here touches matplotlib's global state: figures are created with the object
API (:class:`matplotlib.figure.Figure`), which needs no display and no pyplot.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from forcestate.terms import TERMS, Group

# one colour per term family, used by every figure (colour-blind safe, Okabe-Ito)
GROUP_COLOURS = {
    Group.PRELOAD: "#7f7f7f",
    Group.STIFFNESS: "#0072B2",
    Group.FRICTION: "#D55E00",
    Group.DAMPING: "#009E73",
    Group.MEMORY: "#CC79A7",
}
MEASURED_COLOUR = "#404040"
MODEL_COLOUR = "#E69F00"
# markers of discrete levels (e.g. test amplitudes), Okabe-Ito without the group colours
LEVEL_COLOURS = ("#000000", "#56B4E9", "#E69F00", "#CC79A7", "#0072B2", "#D55E00", "#009E73")
MAP_CMAP = "viridis"
RESIDUAL_CMAP = "RdBu_r"
COUNT_CMAP = "Greys"

REPORT_SIZE = (7.0, 4.6)  # inches: readable at about 700 px wide at 100 dpi
FONT_SIZE = 10

_PREFIXES = ((1e-6, "µ"), (1e-3, "m"), (1.0, ""), (1e3, "k"), (1e6, "M"))


def new_figure(size=REPORT_SIZE) -> Figure:
    """A display-free figure with constrained layout."""
    return Figure(figsize=size, layout="constrained")


def group_colour(group) -> str:
    """The colour of a term family (a :class:`~forcestate.terms.Group` or its name)."""
    return GROUP_COLOURS[Group(group)]


def term_colour(name: str) -> str:
    """The colour of a term, by its family."""
    return GROUP_COLOURS[TERMS[name].group]


def engineering_scale(values, unit: str) -> tuple:
    """A factor and a prefixed unit so that ``values * factor`` reads in 0.1 ... 1000.

    Parameters
    ----------
    values : array_like
        The data (NaN ignored).
    unit : str
        SI unit whose first symbol takes the prefix (``m``, ``m/s``, ``N``).

    Returns
    -------
    (float, str)
        Multiplier and the prefixed unit, e.g. ``(1e3, "mm/s")`` for 0.05 m/s.
    """
    values = np.asarray(values, dtype=float)
    finite = np.abs(values[np.isfinite(values)])
    peak = float(finite.max()) if finite.size else 0.0
    if peak == 0.0 or unit not in ("m", "m/s", "N", "m/s^2", "N/m", "N s/m"):
        return 1.0, unit
    chosen = _PREFIXES[0]
    for size, prefix in _PREFIXES:
        if peak >= size * 0.5:
            chosen = (size, prefix)
    if unit == "m/s^2" and chosen[1] != "":
        return 1.0, "m/s²"
    pretty = unit.replace("^2", "²")
    return 1.0 / chosen[0], chosen[1] + pretty


def label(quantity: str, unit: str) -> str:
    """Axis label ``quantity [unit]``."""
    return f"{quantity} [{unit}]" if unit else quantity
