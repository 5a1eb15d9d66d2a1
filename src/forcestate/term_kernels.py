"""The compiled (numba) term bases: the registry's pointwise forms, once, for every kernel.

:mod:`forcestate.terms` gives each pointwise term a :class:`~forcestate.terms.Form` and a
power; this module evaluates those forms in compiled code, keyed by one integer code a term
(:func:`kernel_code`: the form in the high bits, the power in the low four), for the
streaming fit and map kernels (:mod:`forcestate.stream.kernels`) and the simulator
(:mod:`forcestate.simulate`) alike.  The numpy bases of the fit are built from the same
forms in :mod:`forcestate.terms`; ``tests/test_term_routes.py`` checks that the three routes
agree on every registry term.

The sign enters as an argument ``sg``: the streaming kernels pass sign(x') exactly, the
simulator its regularisation tanh(x' / v_reg).

The kernels that inline :func:`basis_value` are cached on disk by numba in their own
modules, and numba does not see an edit of this file from there: after changing a form,
delete the ``*.nbi``/``*.nbc`` files under ``src/forcestate`` (a stale cache makes
``tests/test_term_routes.py`` fail with that advice).
"""

from __future__ import annotations

from collections.abc import Iterable

import numba
import numpy as np

from forcestate.errors import InputError
from forcestate.terms import SIGN_FORMS, TERMS, Form, get_term

__all__ = ["POWER_BITS", "basis_value", "kernel_code", "kernel_codes", "sign_code"]

POWER_BITS = 4  # the power of a power form fits in the low four bits of its code

# the forms as plain ints for the compiled branches (a Form value is part of this contract)
_CONSTANT, _X_POWER, _V_POWER = int(Form.CONSTANT), int(Form.X_POWER), int(Form.V_POWER)
_DEADBAND_SPRING, _DEADBAND_DAMPER = int(Form.DEADBAND_SPRING), int(Form.DEADBAND_DAMPER)
_SIGN, _ABS_X_SIGN = int(Form.SIGN), int(Form.ABS_X_SIGN)
_POSITIVE, _NEGATIVE, _STRIBECK = int(Form.POSITIVE), int(Form.NEGATIVE), int(Form.STRIBECK)
_MEMORY_STATE = int(Form.MEMORY_STATE)


def kernel_code(name: str) -> int:
    """The compiled kernels' code of a registry term: form << POWER_BITS | power.

    Raises
    ------
    InputError
        For a term that is not pointwise (``boucwen``) or an unknown name.
    """
    term = get_term(name)
    if term.form is None:
        raise InputError(f"term '{name}' is not a pointwise function of the state")
    if not 0 < term.power < 1 << POWER_BITS:
        raise InputError(f"term '{name}': power {term.power} does not fit its kernel code")
    return int(term.form) << POWER_BITS | term.power


def kernel_codes(names: Iterable[str]) -> np.ndarray:
    """Codes of the given terms, shape (n_terms,), int64."""
    return np.array([kernel_code(name) for name in names], dtype=np.int64)


def sign_code(code: int) -> bool:
    """Whether the coded basis depends on the sign of x' (a friction form)."""
    return Form(code >> POWER_BITS) in SIGN_FORMS


POINTWISE = tuple(name for name, term in TERMS.items() if term.form is not None)


@numba.njit(cache=True, nogil=True, inline="always")
def basis_value(code, x, v, q, x_db, v_s, sg):
    """The coded basis at one state: x [m], x' [m/s], q [m], with the sign sg of x'.

    ``x_db`` [m] and ``v_s`` [m/s] are the shape values of the deadband and Stribeck forms.
    """
    form = code >> POWER_BITS
    if form == _X_POWER or form == _V_POWER:
        base = x if form == _X_POWER else v
        value = base
        for _ in range((code & ((1 << POWER_BITS) - 1)) - 1):
            value *= base
        return value
    if form == _CONSTANT:
        return 1.0
    if form == _DEADBAND_SPRING:
        return x - x_db if x > x_db else (x + x_db if x < -x_db else 0.0)
    if form == _DEADBAND_DAMPER:
        return v if abs(x) > x_db else 0.0
    if form == _SIGN:
        return sg
    if form == _ABS_X_SIGN:
        return abs(x) * sg
    if form == _POSITIVE:
        return 0.5 * (1.0 + sg)
    if form == _NEGATIVE:
        return -0.5 * (1.0 - sg)
    if form == _STRIBECK:
        return sg * np.exp(-((v / v_s) ** 2))
    if form == _MEMORY_STATE:
        return q
    return np.nan
