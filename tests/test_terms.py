"""The term registry: names, units, bases."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from forcestate.errors import InputError
from forcestate.terms import (
    TERMS,
    StateData,
    design_matrix,
    evaluate,
    linear_memory_state,
    parse_terms,
    shape_names,
    split_parameters,
    unit_of,
)

REQUIRED = [
    "preload",
    "k1",
    "b1",
    *[f"k{n}" for n in range(2, 10)],
    *[f"b{n}" for n in range(2, 10)],
    "k_db",
    "b_db",
    "f_f",
    "g",
    "kappa",
]


def test_every_term_of_the_paper_is_registered_with_a_unit():
    for name in REQUIRED:
        assert name in TERMS, name
        assert TERMS[name].unit, name
    assert unit_of("k3") == "N/m^3"
    assert unit_of("b2") == "N s^2/m^2"
    assert unit_of("x_db") == "m"
    assert unit_of("p") == "1/s"
    assert unit_of("mass") == "kg"


def test_parse_terms_rejects_unknown_and_duplicates():
    assert parse_terms("k1, b1,k3") == ("k1", "b1", "k3")
    with pytest.raises(InputError, match="unknown term 'k10'"):
        parse_terms("k1,k10")
    with pytest.raises(InputError, match="twice"):
        parse_terms("k1,k1")
    with pytest.raises(InputError, match="empty"):
        parse_terms(" , ")


def test_deadband_basis_matches_eq3():
    x = np.array([-3.0, -1.0, 0.0, 0.5, 1.0, 2.5])
    v = np.array([1.0, -2.0, 3.0, -4.0, 5.0, -6.0])
    state = StateData(x, v)
    cols = design_matrix(["k_db", "b_db"], state, {"x_db": 1.0})
    np.testing.assert_allclose(
        cols[:, 0],
        [-2.0, 0.0, 0.0, 0.0, 0.0, 1.5],
        rtol=0,
        atol=0,
        err_msg="deadband spring k_db (x -+ x_db) outside the gap",
    )
    np.testing.assert_allclose(
        cols[:, 1],
        [1.0, 0.0, 0.0, 0.0, 0.0, -6.0],
        rtol=0,
        atol=0,
        err_msg="deadband damper acts outside the gap only",
    )


def test_missing_shape_parameter_is_an_input_error():
    with pytest.raises(InputError, match="x_db"):
        design_matrix(["k_db"], StateData(np.zeros(3), np.zeros(3)))
    with pytest.raises(InputError, match="x_db"):
        split_parameters({"k_db": 1.0})
    assert shape_names(["k1", "k_db", "b_db", "kappa"]) == ("x_db", "p")


def test_linear_memory_state_matches_analytic_response():
    # q' + p q = v with v = cos(w t): q = (p cos + w sin)/(p^2 + w^2) - p e^{-pt}/(p^2+w^2)
    fs, p, w = 2000.0, 7.0, 2 * np.pi * 3.0
    t = np.arange(4000) / fs
    q = linear_memory_state(np.cos(w * t), p, fs)
    exact = (p * np.cos(w * t) + w * np.sin(w * t) - p * np.exp(-p * t)) / (p**2 + w**2)
    np.testing.assert_allclose(
        q,
        exact,
        rtol=0,
        atol=2e-7 * np.max(np.abs(exact)),
        err_msg="first-order-hold memory state [m]",
    )


@settings(max_examples=40, deadline=None)
@given(
    coefficients=st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=4, max_size=4),
    seed=st.integers(0, 2**31 - 1),
)
def test_evaluate_is_linear_in_the_coefficients(coefficients, seed):
    rng = np.random.default_rng(seed)
    state = StateData(rng.normal(size=50), rng.normal(size=50))
    names = ["preload", "k1", "k3", "f_f"]
    params = dict(zip(names, coefficients, strict=True))
    expected = sum(c * design_matrix([n], state)[:, 0] for n, c in params.items())
    np.testing.assert_allclose(
        evaluate(params, state),
        expected,
        rtol=1e-12,
        atol=1e-9,
        err_msg="F_T is the sum of coefficient times basis [N]",
    )
