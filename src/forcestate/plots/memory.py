"""Multi-test memory analysis: effective stiffness and damping against frequency and amplitude."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from forcestate.errors import InputError
from forcestate.plots._style import (
    GROUP_COLOURS,
    LEVEL_COLOURS,
    MEASURED_COLOUR,
    engineering_scale,
    label,
    new_figure,
)
from forcestate.terms import Group


def _column(values, name: str, n: int | None):
    if values is None:
        return None
    array = np.asarray(values, dtype=float).ravel()
    if n is not None and array.size != n:
        raise InputError(f"{name} has {array.size} values, expected {n}")
    return array


def effective_properties(
    frequency,
    amplitude,
    k_eff,
    b_eff,
    *,
    k_eff_stderr=None,
    b_eff_stderr=None,
    model_curves: Sequence[Mapping] = (),
    amplitude_quantity: str = "displacement amplitude",
    amplitude_unit: str = "m",
    title: str = "Effective stiffness and damping of each test",
):
    """Effective stiffness and damping against test frequency and amplitude.

    Parameters
    ----------
    frequency : array_like, shape (n_tests,)
        Test frequency [Hz].
    amplitude : array_like, shape (n_tests,)
        Test amplitude in ``amplitude_unit`` (SI).
    k_eff, b_eff : array_like, shape (n_tests,)
        Effective stiffness [N/m] and damping [N s/m] of each test.
    k_eff_stderr, b_eff_stderr : array_like, shape (n_tests,), optional
        Standard errors, drawn as 2-sigma error bars (about 95 %).
    model_curves : sequence of mappings, optional
        Fitted memory models; each has ``"label"``, ``"k_eff"`` and ``"b_eff"``
        arrays and either ``"frequency"`` [Hz] (drawn in the frequency panels) or
        ``"amplitude"`` (drawn in the amplitude panels).
    amplitude_quantity, amplitude_unit : str
        What the amplitude is, for the axis label.
    title : str
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
        2 x 2 panels: k_eff and b_eff (rows) against frequency and amplitude
        (columns).  Markers are coloured by the other variable when it takes
        several values.
    """
    f = _column(frequency, "frequency", None)
    n = f.size
    if n == 0:
        raise InputError("no tests to plot")
    a = _column(amplitude, "amplitude", n)
    k = _column(k_eff, "k_eff", n)
    b = _column(b_eff, "b_eff", n)
    dk = _column(k_eff_stderr, "k_eff_stderr", n)
    db = _column(b_eff_stderr, "b_eff_stderr", n)
    sa, ua = engineering_scale(a, amplitude_unit)
    fig = new_figure((10.0, 7.0))
    axes = fig.subplots(2, 2, sharey="row")
    rows = []
    for values, err, quantity, unit, key in (
        (k, dk, "effective stiffness k_eff", "N/m", "k_eff"),
        (b, db, "effective damping b_eff", "N s/m", "b_eff"),
    ):
        scale, shown = engineering_scale(values, unit)
        rows.append((values, err, scale, quantity, shown, key))
    columns = (
        (f, 1.0, "frequency", label("test frequency f", "Hz"), a, sa, ua),
        (a, sa, "amplitude", label(amplitude_quantity, ua), f, 1.0, "Hz"),
    )
    for r, (values, err, vscale, quantity, unit, vkey) in enumerate(rows):
        for c, (xs, xscale, key, xlabel, other, oscale, ounit) in enumerate(columns):
            ax = axes[r, c]
            levels = np.unique(other)
            colours = (
                [MEASURED_COLOUR]
                if levels.size == 1
                else [LEVEL_COLOURS[i % len(LEVEL_COLOURS)] for i in range(levels.size)]
            )
            for level, colour in zip(levels, colours, strict=True):
                sel = other == level
                ax.errorbar(
                    xscale * xs[sel],
                    vscale * values[sel],
                    yerr=None if err is None else 2.0 * vscale * err[sel],
                    fmt="os^Dv<>"[list(levels).index(level) % 7],
                    ms=5,
                    capsize=3,
                    color=colour,
                    label=None if levels.size == 1 else f"{oscale * level:.3g} {ounit}",
                )
            for curve in model_curves:
                if key in curve:
                    ax.plot(
                        xscale * np.asarray(curve[key], float),
                        vscale * np.asarray(curve[vkey], float),
                        color=GROUP_COLOURS[Group.MEMORY],
                        linewidth=1.5,
                        label=curve.get("label", "model"),
                    )
            ax.set_xlabel(xlabel)
            if c == 0:
                ax.set_ylabel(label(quantity, unit))
            ax.grid(alpha=0.3)
            if ax.get_legend_handles_labels()[0] and levels.size <= 8:
                ax.legend(fontsize=7, title=None)
    suffix = " (error bars: 2 standard errors)" if dk is not None or db is not None else ""
    fig.suptitle(title + suffix)
    return fig
