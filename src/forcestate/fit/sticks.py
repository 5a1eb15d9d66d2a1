"""Breakaway rows of sticking joints for the term selection, and the rows they join.

A joint with Stribeck friction that sticks crosses the Stribeck region within a
sample or so, and the samples near zero velocity are not fitted.  The last sample
of every stick (found by :func:`forcestate.fit.linear.breakaway_samples` at the
velocity scale :func:`stick_velocity_scale`) joins the selection's rows at the
static level (:func:`with_stick_rows`); see :mod:`forcestate.fit.selection`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from forcestate.fit.blockstats import solve
from forcestate.fit.scorer import _orthonormal

MIN_STICK_ROWS = 8
STICK_RESOLUTION = 1e-3  # an estimated |x'| below this fraction of the peak is at rest


@dataclass(frozen=True)
class ScoredRows:
    """The rows the term selection scores: the fitted samples, then any breakaway rows.

    Attributes
    ----------
    build : callable
        ``build(names, shape[, rows=...]) -> ndarray (n_rows, len(names))``: the design.
    target : ndarray, shape (n_rows,)
        Fitted force [N] (the breakaway rows weighted).
    plain_columns : ndarray or (ndarray, ndarray)
        The shape-free columns: on all the rows, or on the fitted and the breakaway rows.
    extra_column : ndarray, shape (n_rows,) or None
        The column always in the model (the acceleration [m/s^2], mass fitted).
    positions : ndarray of int, shape (n_rows,)
        Sample position of each row.
    groups : ndarray of int, shape (n_rows,)
        Record of each row.
    mass_force : ndarray, shape (n_rows,) or None
        dM x'' [N] on the rows (0 on the breakaway rows; None: no mass test).
    n_bic : int or float
        Rows of the BIC: the fitted rows, plus tau per breakaway row.
    n_stick : int
        Breakaway rows stacked (0: none).
    """

    build: Callable[..., np.ndarray]
    target: np.ndarray
    plain_columns: np.ndarray | tuple[np.ndarray, np.ndarray]
    extra_column: np.ndarray | None
    positions: np.ndarray
    groups: np.ndarray
    mass_force: np.ndarray | None
    n_bic: int | float
    n_stick: int = 0


def fitted_rows(build_design, target, every_plain, extra_column, row_index, row_group, mass_force):
    """The fitted samples as :class:`ScoredRows`, before any breakaway rows.

    The arguments of :func:`forcestate.fit.selection.select_terms` (``target`` a float
    array); ``every_plain`` names the shape-free columns built once here.
    """
    n = target.size
    return ScoredRows(
        build_design,
        target,
        build_design(every_plain, {}) if every_plain else np.empty((n, 0)),
        extra_column,
        np.arange(n) if row_index is None else np.asarray(row_index),
        np.zeros(n, int) if row_group is None else np.asarray(row_group),
        None if mass_force is None or extra_column is not None else mass_force,
        n,
    )


def with_stick_rows(rows, stick_rows, tau, residual, plain, every_plain, path):
    """``rows`` with the breakaway rows stacked after them, or ``rows`` itself (module docstring).

    ``stick_rows`` is :func:`forcestate.fit.selection.select_terms`'s argument (ignored
    without its x'' when the mass is fitted); ``tau`` [samples] and ``residual`` [N] are
    those of the ``plain`` library on the fitted rows, ``every_plain`` the names of
    ``rows.plain_columns``.  A stack is noted in ``path``.
    """
    if stick_rows is None or (rows.extra_column is not None and len(stick_rows) <= 3):
        return rows
    stacked = stick_stack(rows.build, rows.target, stick_rows, tau, residual, plain)
    if stacked is None:
        return rows
    build, target, m, sigma_b, weight = stacked
    plain_columns = (rows.plain_columns, weight * stick_rows[0](every_plain, {}))  # stacked once
    extra_column = rows.extra_column
    if extra_column is not None:  # the mass fitted: its column on the breakaway rows
        extra_column = np.concatenate([extra_column, weight * np.asarray(stick_rows[3])])
    stick_index = stick_rows[2] if len(stick_rows) > 2 else np.full(m, rows.positions.max())
    positions = np.concatenate([rows.positions, np.asarray(stick_index)])
    groups = np.concatenate([rows.groups, np.zeros(m, int)])
    mass_force = rows.mass_force
    if mass_force is not None:
        mass_force = np.concatenate([mass_force, np.zeros(m)])
    path.append(f"stick rows = {m}, sigma_b = {sigma_b:.3g}")
    return ScoredRows(
        build,
        target,
        plain_columns,
        extra_column,
        positions,
        groups,
        mass_force,
        rows.n_bic + tau * m,
        m,
    )


def stick_velocity_scale(velocity, used, velocity_std):
    """Velocity scale [m/s] below 3x which a sample counts as sticking (or None).

    The estimator's velocity standard deviation, but at least ``STICK_RESOLUTION`` of
    the peak |x'| on the fitted samples: on noise-free records sigma_v is a rounding
    error (1e-12 m/s), while a smoothed velocity is only resolved to about 1e-4 of its
    peak inside a stick, so no stick would be found.
    """
    if velocity_std is None:
        return None
    peak = float(np.max(np.abs(np.asarray(velocity)[used]), initial=0.0))
    return max(float(velocity_std), STICK_RESOLUTION * peak)


def stick_stack(build_design, target, stick_rows, tau, residual, plain):
    """The fitted rows with the breakaway rows appended, or None (module docstring).

    Returns ``(build, target, m, sigma_b, weight)``: the stacked design builder and
    target, the number of breakaway rows, their scatter and their weight.
    """
    build_stick, stick_target = stick_rows[0], np.asarray(stick_rows[1], float)
    sigma = np.sqrt(float(residual @ residual) / target.size)
    weighted = stick_weight(build_stick, stick_target, plain, tau, sigma)
    if weighted is None:
        return None
    m, sigma_b, weight = weighted

    n_fit = target.size

    def stacked(names, shape, build=build_design, rows=None):
        if rows is None:
            return np.vstack([build(names, shape), weight * build_stick(names, shape)])
        if isinstance(rows, slice):
            rows = np.arange(*rows.indices(n_fit + m))
        rows = np.asarray(rows)
        fitted = rows < n_fit
        out = np.empty((rows.size, len(names)))
        out[fitted] = build(names, shape, rows=rows[fitted])
        if not fitted.all():
            out[~fitted] = weight * build_stick(names, shape)[rows[~fitted] - n_fit]
        return out

    return stacked, np.concatenate([target, weight * stick_target]), m, sigma_b, weight


def stick_weight(build_stick, stick_target, plain, tau, sigma):
    """(m, sigma_b, weight) of the breakaway rows, or None when they are too few.

    ``sigma`` [N] is the RMS residual of the plain library on the fitted rows, ``tau``
    its autocorrelation time; the rows weigh sqrt(tau) sigma / sigma_b (sigma_b their
    scatter about the plain library), as :func:`stick_stack` stacks them.
    """
    m = stick_target.size
    if m < MIN_STICK_ROWS:
        return None
    basis = _orthonormal(build_stick(plain, {}))
    rest = stick_target - basis @ (basis.T @ stick_target)
    dof = m - basis.shape[1]
    sigma_b = np.sqrt(float(rest @ rest) / max(dof, 1))
    if dof < MIN_STICK_ROWS // 2 or not sigma_b > 0 or not sigma > 0:
        return None
    return m, sigma_b, np.sqrt(tau) * sigma / sigma_b


def plain_residual(plain_columns, used, target, extra):
    """Residual of the least-squares fit of the columns ``used`` (and the extra column).

    Solved on the column-scaled normal equations (:func:`blockstats.solve`), without
    copying the columns; the residual only sets tau and the noise of the breakaway rows.
    """
    if not used and extra is None:
        return target
    G, g = plain_columns.T @ plain_columns, plain_columns.T @ target
    index = list(used)
    if extra is not None:
        cross = plain_columns.T @ extra
        G = np.block([[G, cross[:, None]], [cross[None, :], np.array([[extra @ extra]])]])
        g = np.append(g, extra @ target)
        index.append(G.shape[0] - 1)
    coefficients = np.zeros(G.shape[0])
    coefficients[index] = solve(G[np.ix_(index, index)], g[index], target.size)[0]
    residual = target - plain_columns @ coefficients[: plain_columns.shape[1]]
    return residual if extra is None else residual - coefficients[-1] * extra
