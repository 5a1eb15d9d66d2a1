"""Every registry term evaluates identically through its three routes.

The fit's numpy bases (:func:`forcestate.terms.design_matrix`), the streaming kernels'
compiled columns (:func:`forcestate.stream.kernels.basis_rows`, and the fused normal-equation
pass) and the simulator's compiled force (:func:`forcestate.simulate.transmitted_force_of`
with the exact sign) are all generated from the registry's pointwise forms; here they are
compared on random states, each against the closed form of the term written out below (an
independent statement of the README's term table), to a relative 1e-12.
"""

from __future__ import annotations

import numpy as np
import pytest

from forcestate.simulate import transmitted_force_of
from forcestate.stream.kernels import TERM_CODES, basis_rows
from forcestate.stream.source import sums_of_chunk
from forcestate.term_kernels import POINTWISE, basis_value, kernel_code, kernel_codes
from forcestate.terms import TERMS, Form, StateData, design_matrix

SHAPE = {"x_db": 4e-4, "v_s": 0.03, "p": 25.0}
RTOL = 1e-12


def _closed_form(name: str, x, v, q):
    """The README's formula of each pointwise term, written out independently."""
    sg = np.sign(v)
    if name[0] in "kb" and name[1:].isdigit():
        return (x if name[0] == "k" else v) ** int(name[1:])
    x_db, v_s = SHAPE["x_db"], SHAPE["v_s"]
    return {
        "preload": np.ones_like(x),
        "k_db": np.where(np.abs(x) > x_db, x - np.sign(x) * x_db, 0.0),
        "b_db": np.where(np.abs(x) > x_db, v, 0.0),
        "f_f": sg,
        "g": np.abs(x) * sg,
        "f_f_pos": (1.0 + sg) / 2.0,
        "f_f_neg": -(1.0 - sg) / 2.0,
        "f_s": sg * np.exp(-((v / v_s) ** 2)),
        "kappa": q,
    }[name]


def _states(seed: int = 11, n: int = 2000):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-2e-3, 2e-3, n)
    v = rng.uniform(-0.2, 0.2, n)
    q = rng.uniform(-1e-3, 1e-3, n)
    x[:3] = [SHAPE["x_db"], -SHAPE["x_db"], 0.0]  # on the deadband edges, at rest
    v[3:6] = 0.0  # at zero velocity (sign 0: both friction levels 1/2)
    return x, v, q


def test_every_term_but_the_hysteresis_is_pointwise():
    assert set(TERMS) - set(POINTWISE) == {"boucwen"}
    assert set(TERM_CODES) == set(POINTWISE) - {"kappa"}, "the stream takes every pointwise term"
    codes = [kernel_code(name) for name in POINTWISE]
    assert len(set(codes)) == len(codes), "two terms share a kernel code"


@pytest.mark.parametrize("name", POINTWISE)
def test_numpy_basis_is_the_closed_form(name):
    x, v, q = _states()
    shape = {k: SHAPE[k] for k in TERMS[name].shape}
    fit = design_matrix((name,), StateData(x, v, 1000.0, memory_state=q), shape)[:, 0]
    expected = _closed_form(name, x, v, q)
    np.testing.assert_allclose(fit, expected, rtol=RTOL, atol=0, err_msg=f"numpy basis {name}")


@pytest.mark.parametrize("name", sorted(TERM_CODES))
def test_stream_kernel_equals_the_numpy_basis(name):
    x, v, _ = _states()
    shape = {k: SHAPE[k] for k in TERMS[name].shape}
    fit = design_matrix((name,), StateData(x, v, 1000.0), shape)[:, 0]
    codes = kernel_codes((name,))
    compiled = basis_rows(x, v, codes, SHAPE["x_db"], SHAPE["v_s"])[:, 0]
    np.testing.assert_allclose(compiled, fit, rtol=RTOL, atol=0, err_msg=f"stream basis {name}")


@pytest.mark.parametrize("name", sorted(TERM_CODES))
def test_stream_normal_equations_use_the_same_basis(name):
    """The fused pass's column (its own fast paths) against the numpy basis: A^T y, A^T A."""
    x, v, _ = _states(seed=12)
    rng = np.random.default_rng(13)
    ft = rng.normal(0.0, 30.0, x.size)
    shape = {k: SHAPE[k] for k in TERMS[name].shape}
    states = np.column_stack([x, v, np.zeros_like(x)])
    sums = sums_of_chunk(states, ft, 0, 0.0, (name,), {**SHAPE, **shape}, ft)
    column = design_matrix((name,), StateData(x, v, 1000.0), shape)[:, 0]
    np.testing.assert_allclose(
        sums.cross[0],
        column @ ft,
        rtol=RTOL,
        atol=1e-13 * float(np.abs(column) @ np.abs(ft)),
        err_msg=f"A^T y of {name}",
    )
    np.testing.assert_allclose(
        sums.gram[0, 0], column @ column, rtol=RTOL, atol=0, err_msg=f"A^T A of {name}"
    )


@pytest.mark.parametrize("name", POINTWISE)
def test_simulator_force_equals_the_numpy_basis(name):
    x, v, q = _states()
    shape = {k: SHAPE[k] for k in TERMS[name].shape}
    coefficient = 1.7
    fit = coefficient * design_matrix((name,), StateData(x, v, 1000.0, memory_state=q), shape)
    simulated = transmitted_force_of({name: coefficient, **shape}, x, v, memory_state=q)
    np.testing.assert_allclose(
        simulated, fit[:, 0], rtol=RTOL, atol=0, err_msg=f"simulator force of {name}"
    )


def test_simulator_sums_the_terms_of_a_model():
    x, v, q = _states(seed=14)
    model = {"preload": 0.3, "k1": 1e4, "b1": 4.0, "k3": 2e9, "f_f": 0.4, "f_f_pos": 0.1}
    model.update({"k_db": 3e3, "x_db": SHAPE["x_db"], "kappa": 2e3, "p": SHAPE["p"]})
    names = [n for n in model if n in TERMS]
    shape = {k: model[k] for k in model if k not in TERMS}
    columns = design_matrix(names, StateData(x, v, 1000.0, memory_state=q), shape)
    expected = columns @ np.array([model[n] for n in names])
    simulated = transmitted_force_of(model, x, v, memory_state=q)
    np.testing.assert_allclose(
        simulated,
        expected,
        rtol=RTOL,
        atol=1e-13 * float(np.max(np.abs(columns) @ np.abs([model[n] for n in names]))),
        err_msg="simulator force of a model",
    )


def test_regularised_sign_enters_the_friction_forms():
    """With v_reg > 0 the simulator's sign is tanh(x'/v_reg) in every friction form."""
    x, v, _ = _states(seed=15)
    v_reg = 0.05
    sg = np.tanh(v / v_reg)
    model = {"f_f": 0.4, "g": 50.0, "f_f_pos": 0.2, "f_f_neg": 0.1, "f_s": 0.3, "v_s": 0.03}
    expected = (
        0.4 * sg
        + 50.0 * np.abs(x) * sg
        + 0.2 * (1 + sg) / 2
        - 0.1 * (1 - sg) / 2
        + 0.3 * sg * np.exp(-((v / 0.03) ** 2))
    )
    simulated = transmitted_force_of(model, x, v, friction_velocity=v_reg)
    np.testing.assert_allclose(simulated, expected, rtol=RTOL, atol=1e-15, err_msg="tanh sign")


def test_forms_cover_the_registry():
    forms = {TERMS[name].form for name in POINTWISE}
    assert forms == set(Form), f"forms without a term: {set(Form) - forms}"


def test_the_friction_pair_is_exactly_a_preload_and_coulomb():
    """f_pos (1 + sg)/2 - f_neg (1 - sg)/2 = (f_pos - f_neg)/2 + (f_pos + f_neg)/2 sg, at rest."""
    x, v, _ = _states(seed=16)
    state = StateData(x, v, 1000.0)
    pair = design_matrix(("f_f_pos", "f_f_neg"), state) @ np.array([0.7, 0.3])
    levels = design_matrix(("preload", "f_f"), state) @ np.array([0.2, 0.5])
    np.testing.assert_allclose(pair, levels, rtol=1e-15, atol=1e-16, err_msg="friction pair")


def test_one_transmitted_force_for_the_fit_and_the_stream():
    """The stream's compiled F_T (with the estimated bias added to x'') is forcemap's F - M x''."""
    from forcestate.forcemap import transmitted_force
    from forcestate.stream.kernels import _transmitted, _transmitted_extent

    rng = np.random.default_rng(17)
    n, mass = 500, 0.9
    force, acceleration = rng.normal(0, 20, n), rng.normal(0, 30, n)
    states = np.column_stack([rng.normal(0, 1e-3, n), rng.normal(0, 0.1, n), rng.normal(0, 1, n)])
    expected = transmitted_force(force, acceleration + states[:, 2], mass)
    out, extent = np.empty(n), np.empty(3)
    assert _transmitted_extent(force, acceleration, states, mass, True, 10, out, extent) == 0
    np.testing.assert_array_equal(out, expected, err_msg="F_T of the extent pass")
    assert _transmitted(force, acceleration, states, mass, True, out)
    np.testing.assert_array_equal(out, expected, err_msg="F_T of the map pass")
    assert _transmitted(force, acceleration, states, mass, False, out)
    np.testing.assert_array_equal(
        out, transmitted_force(force, acceleration, mass), err_msg="F_T without the bias state"
    )


STALE = (
    "compiled kernels disagree with forcestate/term_kernels.py as it is now: a numba cache "
    "compiled before an edit of term_kernels.py (numba does not track the functions a cached "
    "kernel inlines); delete src/forcestate/**/__pycache__/*.nb[ic] and run again"
)


def _fresh_basis(name, x, v, q):
    """basis_value itself (compiled from term_kernels.py as it is now), sample by sample."""
    code = kernel_code(name)
    return np.array(
        [
            basis_value(code, a, b, c, SHAPE["x_db"], SHAPE["v_s"], float(np.sign(b)))
            for a, b, c in zip(x, v, q, strict=True)
        ]
    )


@pytest.mark.parametrize("name", POINTWISE)
def test_compiled_form_is_the_closed_form(name):
    x, v, q = (a[:300] for a in _states())
    np.testing.assert_allclose(
        _fresh_basis(name, x, v, q),
        _closed_form(name, x, v, q),
        rtol=RTOL,
        atol=0,
        err_msg=f"term_kernels.basis_value of {name}",
    )


def test_compiled_kernels_are_built_from_the_current_forms():
    """The stream's columns and the simulator's force use basis_value as it is now."""
    from forcestate.simulate import _force_kernel, pack_parameters

    x, v, q = (a[:300] for a in _states(seed=18))
    for name in TERM_CODES:
        compiled = basis_rows(x, v, kernel_codes((name,)), SHAPE["x_db"], SHAPE["v_s"])[:, 0]
        np.testing.assert_array_equal(compiled, _fresh_basis(name, x, v, 0 * q), err_msg=STALE)
    for name in POINTWISE:
        shape = {k: SHAPE[k] for k in TERMS[name].shape}
        packed = pack_parameters({name: 1.0, **shape}, 0.0)
        compiled = transmitted_force_of({name: 1.0, **shape}, x, v, memory_state=q)
        fresh = [_force_kernel.py_func(a, b, c, packed) for a, b, c in zip(x, v, q, strict=True)]
        np.testing.assert_array_equal(compiled, fresh, err_msg=f"{name}: {STALE}")
