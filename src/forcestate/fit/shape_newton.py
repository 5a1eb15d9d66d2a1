"""Levenberg-Marquardt on the variable-projection residual over a few shape parameters.

The cyclic coordinate search of :mod:`forcestate.fit.separable` crawls along a narrow
valley when two shape parameters are correlated (Bouc-Wen's ``beta_gamma`` and
``beta_delta``, correlated -0.99): each sweep multiplies the distance to the optimum by
about rho^2 (0.988 at rho = -0.994), so its few sweeps end far from it.  This module
takes the coordinate search's point and searches all shape parameters jointly on the
profiled residual vector r(theta) = (I - P(theta)) y (Golub & Pereyra 1973), whose
Jacobian with respect to the shape parameters is taken by central differences
(``DIFFERENCE_STEP`` of each range): the linear coefficients are re-solved at every
difference point, so they are projected out.  It is hand-written, as the bounded Brent
search is (:mod:`forcestate.fit.bounded`), so that a shape fit does not import
scipy.optimize.

The search runs on the fractions u = (s - s_low) / (s_high - s_low) of each range (s the
value, or its logarithm on a log scale), bounded to [0, 1] by projection, with a
Marquardt-scaled damping; a step is taken only when it lowers the RSS.  It has
converged when the Gauss-Newton step from the point is shorter than ``STEP_TOLERANCE``
standard errors of the shape parameters (its length sqrt(d' J'J d) / sigma with
sigma^2 = RSS / n_rows, the white-noise standard error: the intervals of an
autocorrelated residual are wider, and the test is then stricter), or than ``MIN_STEP``
of every range, or when the RSS is at its rounding level.  Parameters on a bound that
the step would push out of the range are held there.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

MAX_ITERATIONS = 40  # Gauss-Newton steps (each: 2 k residuals, then 1..MAX_TRIALS trials)
MAX_TRIALS = 12  # damped steps tried from one point before the search gives up
STEP_TOLERANCE = 1e-3  # converged: Gauss-Newton step below this many standard errors
DIFFERENCE_STEP = 1e-7  # central-difference step, fraction of each range (1e-5 was too
# coarse for Bouc-Wen: its truncation error put the Gauss-Newton step 0.05-0.3 standard
# errors off at the optimum; 1e-6..1e-8 agree)
MIN_STEP = 1e-12  # fraction of each range: a shorter step is no step


@dataclass(frozen=True)
class JointRefinement:
    """Result of :func:`refine_jointly`.

    Attributes
    ----------
    position : ndarray, shape (n_shape,)
        The point found, as fractions of each search range (0 lower, 1 upper bound).
    rss : float
        Residual sum of squares there [N^2].
    iterations : int
        Gauss-Newton steps taken (each lowered the RSS).
    evaluations : int
        Residuals evaluated.
    converged : bool
        Whether the convergence test was met within ``MAX_ITERATIONS``.
    step_in_errors : float
        Length of the last Gauss-Newton step from ``position`` in standard errors.
    reason : str
        Why the search stopped.
    """

    position: np.ndarray
    rss: float
    iterations: int
    evaluations: int
    converged: bool
    step_in_errors: float
    reason: str


def _jacobian(residual_of, u: np.ndarray, r: np.ndarray) -> np.ndarray:
    """dr/du by central differences (one-sided where a bound is closer than the step)."""
    columns = []
    for k in range(u.size):
        up, down = u.copy(), u.copy()
        up[k] = min(u[k] + DIFFERENCE_STEP, 1.0)
        down[k] = max(u[k] - DIFFERENCE_STEP, 0.0)
        r_up = residual_of(up) if up[k] > u[k] else r
        r_down = residual_of(down) if down[k] < u[k] else r
        columns.append((r_up - r_down) / (up[k] - down[k]))
    return np.column_stack(columns)


def _free_of_bounds(u: np.ndarray, gradient: np.ndarray) -> np.ndarray:
    """Parameters the descent may move: not on a bound that it would cross."""
    held_low = (u <= 0.0) & (gradient > 0.0)
    held_high = (u >= 1.0) & (gradient < 0.0)
    return ~(held_low | held_high)


def _gauss_newton_step(normal: np.ndarray, gradient: np.ndarray, free: np.ndarray):
    """The undamped step on the free parameters (least norm if singular) and its length
    squared in the metric J'J [N^2]."""
    step = np.zeros(gradient.size)
    if np.any(free):
        sub = normal[np.ix_(free, free)]
        step[free] = np.linalg.lstsq(sub, -gradient[free], rcond=1e-12)[0]
    return step, float(step @ normal @ step)


def _damped_step(normal, gradient, free, damping) -> np.ndarray:
    """(J'J + damping diag(J'J)) d = -J' r on the free parameters."""
    step = np.zeros(gradient.size)
    sub = normal[np.ix_(free, free)]
    diagonal = np.diag(sub).copy()
    floor = 1e-12 * max(float(np.max(diagonal)), 1e-300)
    diagonal = np.maximum(diagonal, floor)
    step[free] = np.linalg.solve(sub + damping * np.diag(diagonal), -gradient[free])
    return step


def refine_jointly(
    residual_of: Callable[[np.ndarray], np.ndarray],
    start: np.ndarray,
    *,
    rss_floor: float = 0.0,
    max_iterations: int = MAX_ITERATIONS,
) -> JointRefinement:
    """Bounded Levenberg-Marquardt on ``residual_of`` from ``start``.

    Parameters
    ----------
    residual_of : callable
        ``residual_of(u) -> ndarray (n_rows,)``: the profiled residual [N] at the
        fractions ``u`` (shape (n_shape,), each in [0, 1]) of the shape ranges.
    start : ndarray, shape (n_shape,)
        Start point in [0, 1].
    rss_floor : float
        An RSS at or below this is rounding [N^2]: converged there.
    max_iterations : int
        Most Gauss-Newton steps; the point after the last is tested too.

    Returns
    -------
    JointRefinement
        Never a point of higher RSS than ``start``.
    """
    evaluations = [0]

    def evaluate(u):
        evaluations[0] += 1
        return residual_of(u)

    u = np.clip(np.asarray(start, float), 0.0, 1.0)
    r = evaluate(u)
    rss = float(r @ r)
    damping, length, converged = 1e-3, np.inf, False
    reason = f"its budget of {max_iterations} Gauss-Newton steps is used"
    for iterations in range(max_iterations + 1):
        if rss <= rss_floor:
            converged, reason, length = True, "residual at rounding level", 0.0
            break
        jac = _jacobian(evaluate, u, r)
        normal, gradient = jac.T @ jac, jac.T @ r
        free = _free_of_bounds(u, gradient)
        step, metric = _gauss_newton_step(normal, gradient, free)
        length = float(np.sqrt(metric * r.size / rss))
        if length < STEP_TOLERANCE or np.max(np.abs(step)) < MIN_STEP:
            converged, reason = True, "Gauss-Newton step below tolerance"
            break
        if iterations == max_iterations:
            break
        u, r, rss, damping = _damped_descent(evaluate, u, r, rss, (normal, gradient, free), damping)
        if damping is None:
            reason = "no damped step lowers the residual"
            break
    return JointRefinement(u, rss, iterations, evaluations[0], converged, length, reason)


def _damped_descent(evaluate, u, r, rss, system, damping):
    """The first damped step that lowers the RSS, damping raised 4x per failure:
    (u, r, rss, damping / 3); damping None when none of ``MAX_TRIALS`` does."""
    normal, gradient, free = system
    for _trial in range(MAX_TRIALS):
        trial = np.clip(u + _damped_step(normal, gradient, free, damping), 0.0, 1.0)
        if np.max(np.abs(trial - u)) < MIN_STEP:
            break
        r_trial = evaluate(trial)
        rss_trial = float(r_trial @ r_trial)
        if rss_trial < rss:
            return trial, r_trial, rss_trial, max(damping / 3.0, 1e-9)
        damping *= 4.0
    return u, r, rss, None
