"""Breakaway rows of sticking joints for the term selection.

A joint with Stribeck friction that sticks crosses the Stribeck region within a
sample or so, and the samples near zero velocity are not fitted.  The last sample
of every stick (found by :func:`forcestate.fit.linear.breakaway_samples` at the
velocity scale :func:`stick_velocity_scale`) joins the selection's rows at the
static level; see :mod:`forcestate.fit.selection`.
"""

from __future__ import annotations

import numpy as np

from forcestate.fit.blockstats import solve
from forcestate.fit.scorer import _orthonormal

MIN_STICK_ROWS = 8
STICK_RESOLUTION = 1e-3  # an estimated |x'| below this fraction of the peak is at rest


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
