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


LOOP_FRACTIONS = (0.25, 0.5, 0.75, 1.0)
LOOP_SAMPLES = 720  # per displacement cycle
LOOP_CYCLES = 3


def boucwen_cycle(alpha: float, beta_gamma: float, beta_delta: float, amplitude: float):
    """The steady hysteresis loop of the ``boucwen`` term under x = A sin(theta).

    The law is rate independent, so the loop depends on the amplitude alone; the state
    is integrated from rest over three cycles and the last one returned.

    Returns
    -------
    (ndarray, ndarray)
        Displacement x [m] and hysteretic force alpha w [N] over one cycle, shape
        (LOOP_SAMPLES + 1,) each.
    """
    from forcestate.terms import hysteretic_state

    theta = np.linspace(0.0, 2.0 * np.pi * LOOP_CYCLES, LOOP_SAMPLES * LOOP_CYCLES + 1)
    rate = LOOP_SAMPLES / (2.0 * np.pi)  # samples per radian: "time" is the phase
    x = amplitude * np.sin(theta)
    w = hysteretic_state(amplitude * np.cos(theta), beta_gamma, beta_delta, rate)
    last = slice(LOOP_SAMPLES * (LOOP_CYCLES - 1), None)
    return x[last], alpha * w[last]


def hysteresis_figure(parameters: Mapping, displacement=None, hysteretic_force=None):
    """Hysteresis loops of a fitted ``boucwen`` term and their amplitude dependence.

    Parameters
    ----------
    parameters : mapping
        Model values with ``boucwen`` [N/m], ``beta_gamma`` and ``beta_delta`` [1/m]
        (and ``k1`` [N/m] for the total stiffness, when present).
    displacement, hysteretic_force : array_like, shape (n_samples,), optional
        The record's displacement [m] and the measured hysteretic force [N]
        (F - M x'' minus the model's other terms), drawn behind the loops; their
        largest |x| sets the amplitudes of the loops (else 1 mm).

    Returns
    -------
    matplotlib.figure.Figure
        Left: loops alpha w against x at 25, 50, 75 and 100 % of the amplitude.
        Right: the loops' equivalent stiffness (in-phase first harmonic over A, plus
        k1) and loss stiffness (quadrature first harmonic over A) against amplitude.
    """
    missing = [n for n in ("boucwen", "beta_gamma", "beta_delta") if n not in parameters]
    if missing:
        raise InputError(f"a hysteresis figure needs {', '.join(missing)}")
    alpha = float(parameters["boucwen"])
    bg, bd = float(parameters["beta_gamma"]), float(parameters["beta_delta"])
    top = 1e-3
    if displacement is not None:
        top = float(np.max(np.abs(np.asarray(displacement, float)))) or top
    sx, ux = engineering_scale([top], "m")
    fig = new_figure((10.0, 4.5))
    loops, curves = fig.subplots(1, 2)
    if displacement is not None and hysteretic_force is not None:
        loops.plot(
            sx * np.asarray(displacement, float),
            np.asarray(hysteretic_force, float),
            ",",
            color=MEASURED_COLOUR,
            alpha=0.3,
            label="measured",
        )
    for i, fraction in enumerate(LOOP_FRACTIONS):
        x, z = boucwen_cycle(alpha, bg, bd, fraction * top)
        loops.plot(
            sx * x,
            z,
            color=LEVEL_COLOURS[i % len(LEVEL_COLOURS)],
            linewidth=1.4,
            label=f"A = {sx * fraction * top:.3g} {ux}",
        )
    loops.set_xlabel(label("displacement x", ux))
    loops.set_ylabel(label("hysteretic force alpha w", "N"))
    loops.grid(alpha=0.3)
    loops.legend(fontsize=7)
    amplitudes = np.linspace(0.05, 1.0, 20) * top
    k_eq, k_loss = [], []
    for amplitude in amplitudes:
        x, z = boucwen_cycle(alpha, bg, bd, amplitude)
        theta = np.linspace(0.0, 2.0 * np.pi, x.size)[:-1]
        k_eq.append(2.0 * np.mean(z[:-1] * np.sin(theta)) / amplitude)
        k_loss.append(2.0 * np.mean(z[:-1] * np.cos(theta)) / amplitude)
    k1 = float(parameters.get("k1", 0.0))
    curves.plot(
        sx * amplitudes,
        k1 + np.array(k_eq),
        "o-",
        ms=3,
        color=GROUP_COLOURS[Group.STIFFNESS],
        label="equivalent stiffness k1 + k_h",
    )
    curves.plot(
        sx * amplitudes,
        k_loss,
        "s-",
        ms=3,
        color=GROUP_COLOURS[Group.MEMORY],
        label="loss stiffness (loop area / pi A^2)",
    )
    curves.set_xlabel(label("displacement amplitude A", ux))
    curves.set_ylabel(label("stiffness", "N/m"))
    curves.grid(alpha=0.3)
    curves.legend(fontsize=7)
    fig.suptitle("Bouc-Wen hysteresis: loops and amplitude dependence (rate independent)")
    return fig
