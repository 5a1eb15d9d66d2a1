"""forcestate.fit.bounded against scipy.optimize.minimize_scalar(method="bounded")."""

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from forcestate.fit.bounded import minimize_bounded

FUNCTIONS = {
    "quadratic": (lambda x: (x - 0.3) ** 2, (-1.0, 2.0)),
    "quartic off-centre": (lambda x: (x - 1.7) ** 4 + 0.1 * x, (0.0, 10.0)),
    "minimum on the bound": (lambda x: x, (2.0, 5.0)),
    "flat": (lambda x: 1.0, (-3.0, 3.0)),
    "multimodal": (lambda x: np.sin(5.0 * x) + 0.1 * x**2, (-4.0, 4.0)),
    "non-smooth": (lambda x: abs(x - 0.123456), (-1.0, 1.0)),
    "step": (lambda x: float(np.floor(4.0 * x)) ** 2, (-2.0, 2.0)),
    "log of a shape": (lambda s: (np.exp(s) - 3.0) ** 2 / (1.0 + np.exp(s)), (-5.0, 5.0)),
    "narrow interval": (lambda x: np.cos(x), (3.0, 3.0 + 1e-7)),
    "equal bounds": (lambda x: x**2, (1.5, 1.5)),
}


@pytest.mark.parametrize("name", sorted(FUNCTIONS))
@pytest.mark.parametrize("xatol", [1e-5, 1e-9, 1e-3])
def test_equals_scipy_point_for_point(name, xatol):
    func, bounds = FUNCTIONS[name]
    ours_points, scipy_points = [], []

    def ours_f(x):
        ours_points.append(float(x))
        return func(x)

    def scipy_f(x):
        scipy_points.append(float(x))
        return func(x)

    ours = minimize_bounded(ours_f, bounds, xatol=xatol)
    ref = minimize_scalar(scipy_f, bounds=bounds, method="bounded", options={"xatol": xatol})
    np.testing.assert_array_equal(
        ours_points, scipy_points, err_msg=f"{name}: the evaluated points differ from scipy's"
    )
    np.testing.assert_allclose(ours.x, ref.x, rtol=0, atol=0, err_msg=f"{name}: x")
    np.testing.assert_allclose(ours.fun, ref.fun, rtol=0, atol=0, err_msg=f"{name}: f(x)")
    assert ours.nfev == ref.nfev, f"{name}: {ours.nfev} evaluations against {ref.nfev}"
    assert ours.converged == ref.success, name


def test_stops_at_the_evaluation_limit_like_scipy():
    ours = minimize_bounded(np.sin, (0.0, 10.0), xatol=1e-12, max_evaluations=5)
    ref = minimize_scalar(
        np.sin, bounds=(0.0, 10.0), method="bounded", options={"xatol": 1e-12, "maxiter": 5}
    )
    assert not ours.converged and not ref.success
    np.testing.assert_allclose(ours.x, ref.x, rtol=0, atol=0, err_msg="x after 5 evaluations")


def test_finds_a_known_minimum():
    found = minimize_bounded(lambda x: (x - np.pi) ** 2 + 1.0, (0.0, 10.0), xatol=1e-10)
    np.testing.assert_allclose(found.x, np.pi, rtol=0, atol=1e-8, err_msg="argmin of (x-pi)^2")
    np.testing.assert_allclose(found.fun, 1.0, rtol=1e-15, err_msg="min of (x-pi)^2 + 1")


@pytest.mark.parametrize("bounds", [(1.0, 0.0), (0.0, np.inf), (np.nan, 1.0)])
def test_refuses_bad_bounds(bounds):
    with pytest.raises(ValueError, match="bound"):
        minimize_bounded(np.cos, bounds)
