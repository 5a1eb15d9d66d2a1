"""Bounded scalar minimisation (Brent's method) without importing scipy.optimize.

The term selection and the shape searches refine a grid's best cell by Brent's bounded
method (golden sections and parabolic steps, Forsythe, Malcolm & Moler 1977, ``fmin``).
``scipy.optimize.minimize_scalar(method="bounded")`` runs exactly this; importing
scipy.optimize costs a fresh command 0.12-0.18 s (it loads most of scipy's compiled
optimisers), more than the refinement itself.  :func:`minimize_bounded` is the same
algorithm step for step (the same arithmetic in the same order, scipy 1.17's
``_minimize_scalar_bounded``), so its points, and hence every score, equal scipy's to the
last bit (``tests/test_bounded.py`` checks this against scipy on smooth, flat,
multimodal and non-smooth functions).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from math import sqrt

import numpy as np

SQRT_EPS = sqrt(2.2e-16)
GOLDEN_MEAN = 0.5 * (3.0 - sqrt(5.0))


@dataclass(frozen=True)
class BoundedMinimum:
    """The result of :func:`minimize_bounded`.

    Attributes
    ----------
    x : float
        The point found (in the units of the bounds).
    fun : float
        The function's value there.
    nfev : int
        Function evaluations made.
    converged : bool
        False when ``max_evaluations`` stopped the search.
    """

    x: float
    fun: float
    nfev: int
    converged: bool


def _parabolic_step(state: dict, a: float, b: float, tol1: float, tol2: float) -> bool:
    """Try a parabola through the three best points; update ``state``; True if taken."""
    xf, fx = state["xf"], state["fx"]
    r = (xf - state["nfc"]) * (fx - state["ffulc"])
    q = (xf - state["fulc"]) * (fx - state["fnfc"])
    p = (xf - state["fulc"]) * q - (xf - state["nfc"]) * r
    q = 2.0 * (q - r)
    if q > 0.0:
        p = -p
    q = np.abs(q)
    r = state["e"]
    state["e"] = state["rat"]
    if (np.abs(p) < np.abs(0.5 * q * r)) and (p > q * (a - xf)) and (p < q * (b - xf)):
        state["rat"] = (p + 0.0) / q
        x = xf + state["rat"]
        if ((x - a) < tol2) or ((b - x) < tol2):
            xm = 0.5 * (a + b)
            state["rat"] = tol1 * (np.sign(xm - xf) + ((xm - xf) == 0))
        return True
    return False


def _keep(state: dict, x, fu) -> None:
    """Update the three best points after evaluating ``fu = f(x)``."""
    xf = state["xf"]
    if fu <= state["fx"]:
        if x >= xf:
            state["a"] = xf
        else:
            state["b"] = xf
        state["fulc"], state["ffulc"] = state["nfc"], state["fnfc"]
        state["nfc"], state["fnfc"] = xf, state["fx"]
        state["xf"], state["fx"] = x, fu
        return
    if x < xf:
        state["a"] = x
    else:
        state["b"] = x
    if (fu <= state["fnfc"]) or (state["nfc"] == xf):
        state["fulc"], state["ffulc"] = state["nfc"], state["fnfc"]
        state["nfc"], state["fnfc"] = x, fu
    elif (fu <= state["ffulc"]) or (state["fulc"] == xf) or (state["fulc"] == state["nfc"]):
        state["fulc"], state["ffulc"] = x, fu


def minimize_bounded(
    func: Callable[[float], float],
    bounds: tuple[float, float],
    xatol: float = 1e-5,
    max_evaluations: int = 500,
) -> BoundedMinimum:
    """Minimise ``func`` on ``bounds`` by Brent's bounded method.

    As ``scipy.optimize.minimize_scalar(func, bounds=bounds, method="bounded",
    options={"xatol": xatol, "maxiter": max_evaluations})``, point for point.

    Parameters
    ----------
    func : callable
        f(x) -> float.
    bounds : (float, float)
        Finite lower and upper bound, lower <= upper.
    xatol : float
        Absolute tolerance in x (units of the bounds).
    max_evaluations : int
        Most evaluations of ``func``.

    Returns
    -------
    BoundedMinimum
    """
    a, b = bounds
    if not (np.isfinite(a) and np.isfinite(b)):
        raise ValueError("the bounds of a bounded minimisation must be finite")
    if a > b:
        raise ValueError("the lower bound of a bounded minimisation exceeds the upper")
    xf = a + GOLDEN_MEAN * (b - a)
    fx = func(xf)
    state = {"a": a, "b": b, "xf": xf, "fx": fx, "nfc": xf, "fnfc": fx}
    state.update(fulc=xf, ffulc=fx, rat=0.0, e=0.0)
    evaluations, converged = 1, True
    xm = 0.5 * (a + b)
    tol1 = SQRT_EPS * np.abs(xf) + xatol / 3.0
    tol2 = 2.0 * tol1
    while np.abs(state["xf"] - xm) > (tol2 - 0.5 * (state["b"] - state["a"])):
        a, b, xf = state["a"], state["b"], state["xf"]
        if not (np.abs(state["e"]) > tol1 and _parabolic_step(state, a, b, tol1, tol2)):
            state["e"] = (a - xf) if xf >= xm else (b - xf)  # golden-section step
            state["rat"] = GOLDEN_MEAN * state["e"]
        rat = state["rat"]
        x = xf + (np.sign(rat) + (rat == 0)) * np.maximum(np.abs(rat), tol1)
        fu = func(x)
        evaluations += 1
        _keep(state, x, fu)
        xm = 0.5 * (state["a"] + state["b"])
        tol1 = SQRT_EPS * np.abs(state["xf"]) + xatol / 3.0
        tol2 = 2.0 * tol1
        if evaluations >= max_evaluations:
            converged = False
            break
    return BoundedMinimum(float(state["xf"]), float(state["fx"]), evaluations, converged)
