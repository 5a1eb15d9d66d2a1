"""The term registry: names, units, bases."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from forcestate.errors import InputError
from forcestate.terms import (
    TERMS,
    Group,
    StateData,
    _build_registry,
    design_matrix,
    evaluate,
    get_term,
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


def closed_form(name, x, v, q, shape):
    """Each term's basis written from the README's table, independently of terms.py."""
    x_db, v_s = shape["x_db"], shape["v_s"]
    if name == "preload":
        return np.ones_like(x)
    if name[0] in "kb" and name[1:].isdigit():
        return (x if name[0] == "k" else v) ** int(name[1:])
    outside = np.abs(x) > x_db
    forms = {
        "k_db": np.where(outside, x - np.sign(x) * x_db, 0.0),
        "b_db": np.where(outside, v, 0.0),
        "f_f": np.sign(v),
        "g": np.abs(x) * np.sign(v),
        # the half levels at rest (x' = 0): f_f_pos - f_f_neg pair is exactly preload + f_f
        "f_f_pos": np.where(v > 0, 1.0, np.where(v < 0, 0.0, 0.5)),
        "f_f_neg": np.where(v < 0, -1.0, np.where(v > 0, 0.0, -0.5)),
        "f_s": np.sign(v) * np.exp(-((v / v_s) ** 2)),
        "kappa": q,
    }
    return forms[name]


# bases that integrate a state of their own over time; checked against their own closed
# forms (test_boucwen_basis_on_a_constant_velocity_is_the_closed_form)
INTEGRATED_STATE_TERMS = {"boucwen"}

STATE_VALUES = st.floats(-2.0, 2.0, allow_nan=False, allow_subnormal=False)


@settings(max_examples=40, deadline=None)
@given(
    x=st.lists(STATE_VALUES, min_size=1, max_size=30),
    seed=st.integers(0, 2**31 - 1),
    x_db=st.floats(0.01, 1.0),
    v_s=st.floats(0.05, 2.0),
)
def test_every_basis_equals_its_closed_form(x, seed, x_db, v_s):
    rng = np.random.default_rng(seed)
    x = np.asarray(x)
    v = rng.uniform(-2.0, 2.0, x.size)
    v[rng.random(x.size) < 0.2] = 0.0  # sign(0) = 0 and the one-sided levels at rest
    q = rng.normal(size=x.size)
    shape = {"x_db": x_db, "v_s": v_s, "p": 3.0}
    names = tuple(name for name in TERMS if name not in INTEGRATED_STATE_TERMS)
    matrix = design_matrix(names, StateData(x, v, 100.0, memory_state=q), shape)
    for j, name in enumerate(names):
        np.testing.assert_allclose(
            matrix[:, j],
            closed_form(name, x, v, q, shape),
            rtol=1e-12,  # x^9 with |x| <= 2 is exact to a few ulp
            atol=0,
            err_msg=f"basis of {name} [{unit_of(name)} per coefficient unit]",
        )


@settings(max_examples=40, deadline=None)
@given(
    coefficients=st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=5, max_size=5),
    seed=st.integers(0, 2**31 - 1),
)
def test_evaluate_is_the_closed_form_model(coefficients, seed):
    rng = np.random.default_rng(seed)
    x, v = rng.normal(size=50), rng.normal(size=50)
    names = ["preload", "k1", "k3", "f_f", "k_db"]
    params = {**dict(zip(names, coefficients, strict=True)), "x_db": 0.5}
    shape = {"x_db": 0.5, "v_s": 1.0}
    expected = sum(params[n] * closed_form(n, x, v, None, shape) for n in names)
    scale = 1e3 * (1 + np.max(np.abs(x)) ** 3)  # size of the largest contribution [N]
    np.testing.assert_allclose(
        evaluate(params, StateData(x, v)),
        expected,
        rtol=0,
        atol=1e-12 * scale,
        err_msg="F_T = C + k1 x + k3 x^3 + f_f sign(x') + k_db (x - sign(x) x_db) [N]",
    )


@settings(max_examples=40, deadline=None)
@given(
    first=st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=6, max_size=6),
    second=st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=6, max_size=6),
    factor=st.floats(-10.0, 10.0, allow_nan=False),
    seed=st.integers(0, 2**31 - 1),
)
def test_superposition_of_terms(first, second, factor, seed):
    """F_T is linear in the coefficients at fixed shape values (the paper's Eq. 2)."""
    rng = np.random.default_rng(seed)
    state = StateData(rng.normal(size=40), rng.normal(size=40), 200.0)
    names = ["preload", "k1", "b2", "g", "f_s", "kappa"]
    shape = {"v_s": 0.7, "p": 4.0}
    one = {**dict(zip(names, first, strict=True)), **shape}
    two = {**dict(zip(names, second, strict=True)), **shape}
    both = {**{n: a + b for n, a, b in zip(names, first, second, strict=True)}, **shape}
    scaled = {**{n: factor * a for n, a in zip(names, first, strict=True)}, **shape}
    size = 1e3 * np.max(np.abs(design_matrix(names, state, shape))) * len(names)
    np.testing.assert_allclose(
        evaluate(both, state),
        evaluate(one, state) + evaluate(two, state),
        rtol=0,
        atol=1e-12 * size,
        err_msg="F_T(a + b) = F_T(a) + F_T(b) [N]",
    )
    np.testing.assert_allclose(
        evaluate(scaled, state),
        factor * evaluate(one, state),
        rtol=0,
        atol=1e-12 * size * max(1.0, abs(factor)),
        err_msg="F_T(c a) = c F_T(a) [N]",
    )


README_UNITS = {  # the README's table of term names
    "preload": "N",
    "k1": "N/m",
    "b1": "N s/m",
    "k_db": "N/m",
    "b_db": "N s/m",
    "f_f": "N",
    "g": "N/m",
    "f_f_pos": "N",
    "f_f_neg": "N",
    "f_s": "N",
    "kappa": "N/m",
    "boucwen": "N/m",
    **{f"k{n}": f"N/m^{n}" for n in range(2, 10)},
    **{f"b{n}": f"N s^{n}/m^{n}" for n in range(2, 10)},
}


def test_a_freshly_built_registry_is_the_readme_table():
    """The registry as terms.py builds it (not the imported copy) against the README."""
    registry = _build_registry()
    assert set(registry) == set(README_UNITS)
    assert list(registry)[:3] == ["preload", "k1", "b1"]
    rng = np.random.default_rng(2)
    x, v, q = rng.uniform(-2, 2, 64), rng.uniform(-2, 2, 64), rng.normal(size=64)
    x[:4], v[4:8] = [0.5, -0.5, 0.3, -0.3], 0.0  # on the deadband edge, inside it, at rest
    shape = {"x_db": 0.5, "v_s": 0.8, "p": 3.0}
    state = StateData(x, v, 100.0, memory_state=q)
    sign_terms = {"f_f", "g", "f_f_pos", "f_f_neg", "f_s"}
    for name, term in registry.items():
        assert term.name == name and term.unit == README_UNITS[name], name
        assert term.uses_sign == (name in sign_terms), name
        expected_group = (
            Group.PRELOAD
            if name == "preload"
            else Group.MEMORY
            if name in ("kappa", "boucwen")
            else Group.FRICTION
            if name in sign_terms
            else Group.STIFFNESS
            if name.startswith("k")
            else Group.DAMPING
        )
        assert term.group == expected_group, name
        assert term.shape == {
            "k_db": ("x_db",),
            "b_db": ("x_db",),
            "f_s": ("v_s",),
            "kappa": ("p",),
            "boucwen": ("beta_gamma", "beta_delta"),
        }.get(name, ()), name
        if name in INTEGRATED_STATE_TERMS:
            continue
        np.testing.assert_allclose(
            np.asarray(term.basis(state, shape), dtype=float),
            closed_form(name, x, v, q, shape),
            rtol=1e-12,
            atol=0,
            err_msg=f"basis of {name}",
        )
    # the memory basis integrates q' + p q = x' itself when q is not given
    integrated = registry["kappa"].basis(StateData(x, v, 100.0), shape)
    np.testing.assert_allclose(
        integrated,
        linear_memory_state(v, 3.0, 100.0),
        rtol=1e-12,
        atol=0,
        err_msg="memory state q [m]",
    )


def test_names_units_and_shape_checks():
    assert unit_of("v_s") == "m/s" and unit_of("k_db") == "N/m"
    assert shape_names(["b_db", "k_db", "f_s"]) == ("x_db", "v_s")
    assert parse_terms(["k1", "b1"]) == ("k1", "b1")
    with pytest.raises(InputError, match=r"unknown term 'q'; valid terms: preload, k1, b1"):
        get_term("q")
    with pytest.raises(InputError, match="unknown parameter 'zeta'"):
        split_parameters({"k1": 1.0, "zeta": 2.0})
    coefficients, shape = split_parameters({"k1": 1, "k_db": 2.0, "x_db": 3})
    assert coefficients == {"k1": 1.0, "k_db": 2.0} and shape == {"x_db": 3.0}
    assert all(type(value) is float for value in (*coefficients.values(), *shape.values()))
    state = StateData(np.arange(3.0), np.ones(3))
    np.testing.assert_array_equal(evaluate({}, state), np.zeros(3))
    assert evaluate({"x_db": 1.0}, state).shape == (3,)
    assert design_matrix([], state).shape == (3, 0)
    with pytest.raises(InputError, match=r"shape parameter\(s\) v_s needed but not given"):
        design_matrix(["f_s"], state, {"x_db": 1.0})


def test_memory_state_accepts_any_positive_p_and_refuses_the_rest():
    # p = 0.5 1/s (a 2 s memory) against the analytic response of q' + p q = cos(w t)
    fs, p, w = 200.0, 0.5, 2 * np.pi * 2.0
    t = np.arange(2000) / fs
    exact = (p * np.cos(w * t) + w * np.sin(w * t) - p * np.exp(-p * t)) / (p**2 + w**2)
    np.testing.assert_allclose(
        linear_memory_state(np.cos(w * t), p, fs),
        exact,
        rtol=0,
        atol=1e-5 * np.max(np.abs(exact)),
        err_msg="memory state q [m] with p below 1 1/s",
    )
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(InputError, match="p must be positive"):
            linear_memory_state(np.ones(5), bad, fs)
    with pytest.raises(InputError, match="a memory term needs the sample rate"):
        linear_memory_state(np.ones(5), 1.0, None)


@settings(max_examples=20, deadline=None)
@given(
    speed=st.floats(1e-3, 1.0),
    beta_gamma=st.floats(-400.0, 900.0),
    beta_delta=st.floats(-900.0, 900.0),
)
def test_boucwen_basis_on_a_constant_velocity_is_the_closed_form(speed, beta_gamma, beta_delta):
    """From rest at constant x' = v0 > 0, w >= 0 and w' = v0 (1 - (bg + bd) w), so
    w(t) = (1 - exp(-(bg + bd) v0 t)) / (bg + bd): a closed form the RK4 basis must meet."""
    from hypothesis import assume

    rate = beta_gamma + beta_delta
    assume(rate > 1.0)  # bounded growth (w tends to 1 / rate)
    fs = 2000.0
    t = np.arange(400) / fs
    velocity = np.full(t.size, speed)
    basis = design_matrix(
        ["boucwen"],
        StateData(np.zeros(t.size), velocity, fs),
        {"beta_gamma": beta_gamma, "beta_delta": beta_delta},
    )[:, 0]
    exact = -np.expm1(-rate * speed * t) / rate
    # RK4 with h = 1/(2 fs): the relative error of the first sample is (h r v0)^4 / 120,
    # and it only shrinks as w saturates; twice that bound
    step = rate * speed / (2 * fs)
    np.testing.assert_allclose(
        basis,
        exact,
        rtol=2 * step**4 / 120 + 1e-12,
        atol=1e-12 / rate,
        err_msg=f"Bouc-Wen state w [m], bg={beta_gamma}, bd={beta_delta}, v0={speed}",
    )


# the formula of each term as the README's term table states it (abs(a) written |a|)
README_FORMULAS = {
    "preload": "C",
    "k1": "K_1 x",
    "b1": "B_1 x'",
    **{f"k{n}": f"K_{n} x^{n}" for n in range(2, 10)},
    **{f"b{n}": f"B_{n} x'^{n}" for n in range(2, 10)},
    "k_db": "k_db (x - sign(x) x_db) for |x| > x_db",
    "b_db": "deadband damper b_db x' for |x| > x_db",
    "f_f": "Coulomb friction F_F sign(x')",
    "g": "g |x| sign(x')",
    "f_f_pos": "friction level",
    "f_f_neg": "friction level",
    "f_s": "f_s sign(x') exp(-(x'/v_s)^2)",
    "kappa": "kappa q",
    "boucwen": "Bouc-Wen hysteresis alpha w, w' = x' - beta_gamma |x'| w - beta_delta x' |w|",
}


def test_every_description_states_the_readme_formula():
    registry = _build_registry()
    assert set(registry) == set(README_FORMULAS)
    for name, term in registry.items():
        assert isinstance(term.description, str), name
        assert README_FORMULAS[name] in term.description, (name, term.description)


def test_missing_shape_parameters_are_all_named():
    state = StateData(np.zeros(3), np.zeros(3))
    with pytest.raises(InputError) as error:
        design_matrix(["k_db", "f_s"], state)
    assert str(error.value) == "shape parameter(s) x_db, v_s needed but not given"


@pytest.mark.parametrize("half", [0.0, 5e-4, 1e-3, 1e-2])
def test_deadband_spring_equals_the_three_way_definition_bit_for_bit(half):
    rng = np.random.default_rng(11)
    x = 1e-3 * rng.standard_normal(10_007)
    x[:5] = [1e-3, -1e-3, 0.0, -0.0, 2e-3]  # on the gap's edges and signed zeros
    state = StateData(x, np.zeros_like(x), 1000.0)
    reference = np.where(x > half, x - half, np.where(x < -half, x + half, 0.0))
    found = get_term("k_db").basis(state, {"x_db": half})
    np.testing.assert_array_equal(
        found.view(np.int64), reference.view(np.int64), err_msg=f"k_db at x_db = {half} m"
    )


@pytest.mark.parametrize("v_s", [1e-3, 0.05, 0.3])
def test_stribeck_equals_its_formula_bit_for_bit(v_s):
    v = 0.1 * np.random.default_rng(12).standard_normal(10_007)
    v[:2] = [0.0, -0.0]
    state = StateData(np.zeros_like(v), v, 1000.0)
    reference = np.sign(v) * np.exp(-((v / v_s) ** 2))
    found = get_term("f_s").basis(state, {"v_s": v_s})
    np.testing.assert_array_equal(
        found.view(np.int64), reference.view(np.int64), err_msg=f"f_s at v_s = {v_s} m/s"
    )


def test_stribeck_of_a_tiny_velocity_scale_is_its_limit_without_a_warning():
    """v_s = 1e-300: (x'/v_s)^2 overflows to inf, exp(-inf) = 0 exactly; before, numpy
    printed an overflow RuntimeWarning ahead of the one-line error that follows."""
    import warnings

    from forcestate.terms import StateData, design_matrix

    velocity = np.linspace(-1.0, 1.0, 5)
    state = StateData(1e-3 * velocity, velocity, 1000.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        column = design_matrix(("f_s",), state, {"v_s": 1e-300})[:, 0]
    np.testing.assert_array_equal(column, np.zeros(5), err_msg="the v_s -> 0 limit")
