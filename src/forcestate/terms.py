"""The force components of the transmitted force (Eq. 3 and Eq. 5 of the paper).

This module is the only place a term is defined.  Each :class:`Term` has a stable
``name`` used everywhere (API, CLI, JSON, plots), the SI ``unit`` of its linear
coefficient, a ``basis`` that maps the state to the column multiplying that
coefficient, and the names of the shape parameters the basis depends on
(``x_db`` for the deadband terms, ``p`` for linear memory, ``v_s`` for Stribeck
friction).  The transmitted force of a model is

    F_T(x, x', q) = sum_j  c_j * basis_j(x, x', q; shape)

so the coefficients enter linearly and the shape parameters nonlinearly.

Term names
----------
=========== =============================================== ==============
name        force component                                 unit
=========== =============================================== ==============
preload     C                                               N
k1          K_1 x                                           N/m
b1          B_1 x'                                          N s/m
k{n}        K_n x^n, n = 2..9                               N/m^n
b{n}        B_n x'^n, n = 2..9                              N s^n/m^n
k_db        deadband spring k_db (x -+ x_db) outside |x|<x_db N/m
b_db        deadband damper b_db x' outside |x| < x_db      N s/m
f_f         Coulomb friction F_F sign(x')                   N
g           displacement-dependent friction g |x| sign(x')  N/m
f_f_pos     friction level for x' > 0: (1 + sign x')/2      N
f_f_neg     friction level for x' < 0: -(1 - sign x')/2     N
f_s         Stribeck excess f_s sign(x') exp(-(x'/v_s)^2)   N
kappa       linear memory kappa q, q' + p q = x'            N/m
boucwen     Bouc-Wen hysteresis alpha w,                    N/m
            w' = x' - beta_gamma |x'| w - beta_delta x' |w|
=========== =============================================== ==============

Shape parameters: ``x_db`` [m] (deadband half-width), ``p`` [1/s] (memory inverse
time constant), ``v_s`` [m/s] (Stribeck velocity), ``beta_gamma`` and ``beta_delta``
[1/m] (the identifiable products of the Bouc-Wen law with nu = 1; the hysteretic force
is z = alpha w, so z' = alpha x' - beta_gamma |x'| z - beta_delta x' |z| for alpha > 0).

Pointwise forms
---------------
Every term but ``boucwen`` is a pointwise function of (x, x', q) and the sign of x': its
:class:`Form` and power.  The registry builds each term's numpy basis (the fit) from its
form here, and :mod:`forcestate.term_kernels` compiles the same forms once (numba) for the
streaming kernels and the simulator, keyed by :func:`kernel_code`; with the sign taken as
``sign(x')`` the three agree to rounding (``tests/test_term_routes.py``).  The simulator
passes the regularised sign tanh(x'/v_reg) instead.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from enum import IntEnum, StrEnum

import numpy as np

from forcestate.errors import InputError
from forcestate.signals import fourth_order_hold


class Group(StrEnum):
    """Families of terms, in the order a reconstruction adds them (Fig. 10)."""

    PRELOAD = "preload"
    STIFFNESS = "stiffness"
    FRICTION = "friction"
    DAMPING = "damping"
    MEMORY = "memory"


class Form(IntEnum):
    """The pointwise formula of a basis (sg: the sign of x', or its regularisation).

    The values are part of the compiled kernels' contract (:mod:`forcestate.term_kernels`
    branches on them): change them only together with that module.
    """

    CONSTANT = 0  # 1
    X_POWER = 1  # x^n
    V_POWER = 2  # x'^n
    DEADBAND_SPRING = 3  # x - x_db for x > x_db, x + x_db for x < -x_db, else 0
    DEADBAND_DAMPER = 4  # x' for |x| > x_db, else 0
    SIGN = 5  # sg
    ABS_X_SIGN = 6  # |x| sg
    POSITIVE = 7  # (1 + sg) / 2
    NEGATIVE = 8  # -(1 - sg) / 2
    STRIBECK = 9  # sg exp(-(x'/v_s)^2)
    MEMORY_STATE = 10  # q


SIGN_FORMS = frozenset({Form.SIGN, Form.ABS_X_SIGN, Form.POSITIVE, Form.NEGATIVE, Form.STRIBECK})


@dataclass(frozen=True)
class ShapeParameter:
    """A parameter that enters a basis nonlinearly.

    Attributes
    ----------
    name : str
        Stable name (``x_db``, ``p``, ``v_s``).
    unit : str
        SI unit.
    description : str
        What it is.
    domain : str
        Its physical range: ``"positive"`` (> 0), ``"non-negative"`` (>= 0) or ``"real"``.
    """

    name: str
    unit: str
    description: str
    domain: str = "non-negative"


SHAPE_PARAMETERS = {
    "x_db": ShapeParameter("x_db", "m", "deadband half-width"),
    "p": ShapeParameter("p", "1/s", "inverse time constant of the linear memory state", "positive"),
    "v_s": ShapeParameter("v_s", "m/s", "Stribeck velocity", "positive"),
    "beta_gamma": ShapeParameter(
        "beta_gamma", "1/m", "Bouc-Wen product beta gamma (nu = 1)", "real"
    ),
    "beta_delta": ShapeParameter(
        "beta_delta", "1/m", "Bouc-Wen product beta delta (nu = 1)", "real"
    ),
}


@dataclass(frozen=True)
class StateData:
    """The state a basis is evaluated on.

    Attributes
    ----------
    displacement : ndarray, shape (n_samples,)
        Relative displacement across the joint [m].
    velocity : ndarray, shape (n_samples,)
        Relative velocity [m/s].
    sample_rate : float or None
        Sample rate fs [Hz]; needed only by memory terms, whose state is integrated.
    memory_state : ndarray, shape (n_samples,) or None
        The linear memory state q [m] when it is known (e.g. from a simulator);
        otherwise it is computed from ``velocity`` and ``p``.
    """

    displacement: np.ndarray
    velocity: np.ndarray
    sample_rate: float | None = None
    memory_state: np.ndarray | None = None


@dataclass(frozen=True)
class Term:
    """One superposable force component.

    Attributes
    ----------
    name : str
        Stable name of the coefficient.
    unit : str
        SI unit of the coefficient.
    description : str
        The formula in words.
    group : Group
        Family (stiffness, damping, friction, ...).
    basis : callable
        ``basis(state: StateData, shape: Mapping[str, float]) -> ndarray``, the column
        multiplying the coefficient, shape (n_samples,).
    shape : tuple of str
        Names of the shape parameters the basis needs.
    uses_sign : bool
        True when the basis jumps at zero velocity (friction); such terms are fit
        on samples away from zero velocity.
    form : Form or None
        The pointwise formula the compiled kernels evaluate (None: not pointwise).
    power : int
        The exponent n of the power forms (1 otherwise).
    """

    name: str
    unit: str
    description: str
    group: Group
    basis: Callable[[StateData, Mapping[str, float]], np.ndarray]
    shape: tuple[str, ...] = ()
    uses_sign: bool = False
    form: Form | None = None
    power: int = 1


def linear_memory_state(
    velocity: np.ndarray, inverse_time_constant: float, sample_rate: float
) -> np.ndarray:
    """Integrate the linear memory state q' + p q = x' from rest.

    Parameters
    ----------
    velocity : ndarray, shape (n_samples,)
        Relative velocity x' [m/s].
    inverse_time_constant : float
        p [1/s], positive.
    sample_rate : float
        Sample rate fs [Hz].

    Returns
    -------
    ndarray, shape (n_samples,)
        q [m]: the exact first-order-hold recursion, fed with the fourth-order
        corrected velocity (:func:`forcestate.signals.fourth_order_hold`).
    """
    if sample_rate is None:
        raise InputError("a memory term needs the sample rate")
    p = float(inverse_time_constant)
    if not p > 0.0:
        raise InputError(f"memory inverse time constant p must be positive, got {p}")
    h = 1.0 / sample_rate
    decay = np.exp(-p * h)
    # exact first-order-hold weights of 1/(s+p): q[n] = e q[n-1] + w0 v[n-1] + w1 v[n]
    ph = p * h
    w1 = (ph - 1.0 + decay) / (p * ph)
    w0 = (1.0 - decay) / p - w1
    velocity = fourth_order_hold(velocity)
    from scipy import signal

    # initial filter state chosen so that q = 0 at the first sample (start from rest)
    state, _ = signal.lfilter([w1, w0], [1.0, -decay], velocity, zi=[-w1 * velocity[0]])
    return state


def _power(n: int, which: str) -> Callable:
    """x^n or x'^n by repeated multiplication (numpy's pow path is ~15x slower)."""

    def basis(s, shape):
        base = s.displacement if which == "x" else s.velocity
        out = base * base if n > 1 else base.copy()
        for _ in range(n - 2):
            out *= base
        return out

    return basis


def _deadband_spring(s: StateData, shape: Mapping) -> np.ndarray:
    """x - clip(x, -x_db, x_db): x - x_db above the gap, x + x_db below it, 0 inside (the
    same values as the three-way ``where``, in two passes instead of five)."""
    x, half = np.asarray(s.displacement, dtype=float), shape["x_db"]
    if not half >= 0.0:
        return np.where(x > half, x - half, np.where(x < -half, x + half, 0.0))
    out = np.clip(x, -half, half)
    return np.subtract(x, out, out=out)


def _stribeck(s: StateData, shape: Mapping) -> np.ndarray:
    """sign(x') exp(-(x'/v_s)^2), each operation in one buffer (no temporaries); a tiny v_s
    overflows (x'/v_s)^2 to inf, whose exp(-inf) = 0 is the exact limit (no warning)."""
    with np.errstate(over="ignore"):
        out = np.divide(s.velocity, shape["v_s"])
        np.multiply(out, out, out=out)
    np.negative(out, out=out)
    np.exp(out, out=out)
    return np.multiply(np.sign(s.velocity), out, out=out)


def _memory(s: StateData, shape: Mapping) -> np.ndarray:
    if s.memory_state is not None:
        return s.memory_state
    return linear_memory_state(s.velocity, shape["p"], s.sample_rate)


def _numpy_basis(form: Form, power: int) -> Callable[[StateData, Mapping], np.ndarray]:
    """The vectorised basis of a pointwise form (sg = sign(x'))."""
    if form == Form.X_POWER:
        return _power(power, "x")
    if form == Form.V_POWER:
        return _power(power, "v")
    return {
        Form.CONSTANT: lambda s, shape: np.ones_like(s.displacement),
        Form.DEADBAND_SPRING: _deadband_spring,
        Form.DEADBAND_DAMPER: lambda s, shape: np.where(
            np.abs(s.displacement) > shape["x_db"], s.velocity, 0.0
        ),
        Form.SIGN: lambda s, shape: np.sign(s.velocity),
        Form.ABS_X_SIGN: lambda s, shape: np.abs(s.displacement) * np.sign(s.velocity),
        Form.POSITIVE: lambda s, shape: 0.5 * (1.0 + np.sign(s.velocity)),
        Form.NEGATIVE: lambda s, shape: -0.5 * (1.0 - np.sign(s.velocity)),
        Form.STRIBECK: _stribeck,
        Form.MEMORY_STATE: _memory,
    }[form]


def _pointwise(
    name: str,
    unit: str,
    description: str,
    group: Group,
    form: Form,
    power: int = 1,
    shape: tuple[str, ...] = (),
) -> Term:
    """A term given by its pointwise form: its numpy basis is built from the form."""
    return Term(
        name,
        unit,
        description,
        group,
        _numpy_basis(form, power),
        shape=shape,
        uses_sign=form in SIGN_FORMS,
        form=form,
        power=power,
    )


def hysteretic_state(velocity, beta_gamma: float, beta_delta: float, sample_rate) -> np.ndarray:
    """Integrate the Bouc-Wen state w' = x' - beta_gamma |x'| w - beta_delta x' |w| from rest.

    Parameters
    ----------
    velocity : ndarray, shape (n_samples,)
        Relative velocity x' [m/s] (cubic between samples).
    beta_gamma, beta_delta : float
        Shape parameters [1/m].
    sample_rate : float
        fs [Hz].

    Returns
    -------
    ndarray, shape (n_samples,)
        w [m] (RK4, 2 steps a sample; see :mod:`forcestate.memory.boucwen_sim`).
    """
    from forcestate.memory.boucwen_state import z_in_time_kernel

    if sample_rate is None:
        raise InputError("the boucwen term needs the sample rate")
    velocity = np.ascontiguousarray(velocity, dtype=float)
    w = z_in_time_kernel(velocity, 1.0 / sample_rate, 1.0, beta_gamma, beta_delta, 1.0, 2)
    if not np.all(np.isfinite(w)) or np.max(np.abs(w)) > 1e150:
        return np.zeros(velocity.size)  # a diverging trial law explains nothing
    return w


def _hysteresis(s: StateData, shape: Mapping) -> np.ndarray:
    return hysteretic_state(s.velocity, shape["beta_gamma"], shape["beta_delta"], s.sample_rate)


def _build_registry() -> dict:
    terms = [
        _pointwise("preload", "N", "constant preload C", Group.PRELOAD, Form.CONSTANT),
        _pointwise("k1", "N/m", "linear spring K_1 x", Group.STIFFNESS, Form.X_POWER, 1),
        _pointwise("b1", "N s/m", "linear damper B_1 x'", Group.DAMPING, Form.V_POWER, 1),
    ]
    for n in range(2, 10):
        terms.append(
            _pointwise(
                f"k{n}", f"N/m^{n}", f"power spring K_{n} x^{n}", Group.STIFFNESS, Form.X_POWER, n
            )
        )
    for n in range(2, 10):
        terms.append(
            _pointwise(
                f"b{n}",
                f"N s^{n}/m^{n}",
                f"power damper B_{n} x'^{n}",
                Group.DAMPING,
                Form.V_POWER,
                n,
            )
        )
    terms += [
        _pointwise(
            "k_db",
            "N/m",
            "deadband spring k_db (x - sign(x) x_db) for |x| > x_db",
            Group.STIFFNESS,
            Form.DEADBAND_SPRING,
            shape=("x_db",),
        ),
        _pointwise(
            "b_db",
            "N s/m",
            "deadband damper b_db x' for |x| > x_db",
            Group.DAMPING,
            Form.DEADBAND_DAMPER,
            shape=("x_db",),
        ),
        _pointwise("f_f", "N", "Coulomb friction F_F sign(x')", Group.FRICTION, Form.SIGN),
        _pointwise(
            "g",
            "N/m",
            "displacement-dependent friction g |x| sign(x')",
            Group.FRICTION,
            Form.ABS_X_SIGN,
        ),
        _pointwise(
            "f_f_pos",
            "N",
            "friction level for positive velocity, (1 + sign(x'))/2",
            Group.FRICTION,
            Form.POSITIVE,
        ),
        _pointwise(
            "f_f_neg",
            "N",
            "friction level for negative velocity (force -f_f_neg), -(1 - sign(x'))/2",
            Group.FRICTION,
            Form.NEGATIVE,
        ),
        _pointwise(
            "f_s",
            "N",
            "Stribeck excess friction f_s sign(x') exp(-(x'/v_s)^2)",
            Group.FRICTION,
            Form.STRIBECK,
            shape=("v_s",),
        ),
        _pointwise(
            "kappa",
            "N/m",
            "linear memory kappa q with q' + p q = x'",
            Group.MEMORY,
            Form.MEMORY_STATE,
            shape=("p",),
        ),
        Term(
            "boucwen",
            "N/m",
            "Bouc-Wen hysteresis alpha w, w' = x' - beta_gamma |x'| w - beta_delta x' |w|",
            Group.MEMORY,
            _hysteresis,
            shape=("beta_gamma", "beta_delta"),
        ),
    ]
    return {term.name: term for term in terms}


TERMS = _build_registry()


def get_term(name: str) -> Term:
    """The registered term called ``name``.

    Raises
    ------
    InputError
        For an unknown name, listing the valid ones.
    """
    try:
        return TERMS[name]
    except KeyError:
        valid = ", ".join(TERMS)
        raise InputError(f"unknown term '{name}'; valid terms: {valid}") from None


def parse_terms(spec: str | Iterable[str]) -> tuple:
    """Parse ``"k1,b1,k3"`` (or an iterable of names) into validated term names.

    Raises
    ------
    InputError
        For an unknown, duplicated or empty term list.
    """
    names = [part.strip() for part in spec.split(",")] if isinstance(spec, str) else list(spec)
    names = [name for name in names if name]
    if not names:
        raise InputError("the term list is empty")
    seen = set()
    for name in names:
        get_term(name)
        if name in seen:
            raise InputError(f"term '{name}' is listed twice")
        seen.add(name)
    return tuple(names)


def shape_names(terms: Iterable[str]) -> tuple:
    """The shape parameters the given terms need, in first-use order."""
    out = []
    for name in terms:
        for shape in get_term(name).shape:
            if shape not in out:
                out.append(shape)
    return tuple(out)


def unit_of(name: str) -> str:
    """SI unit of a coefficient, a shape parameter or ``mass``."""
    if name == "mass":
        return "kg"
    if name in SHAPE_PARAMETERS:
        return SHAPE_PARAMETERS[name].unit
    return get_term(name).unit


def design_matrix(terms: Iterable[str], state: StateData, shape: Mapping | None = None):
    """Columns of the given terms evaluated on ``state``.

    Parameters
    ----------
    terms : iterable of str
        Term names.
    state : StateData
        Displacement [m] and velocity [m/s], shape (n_samples,) each.
    shape : mapping of str to float, optional
        Values of the shape parameters the terms need.

    Returns
    -------
    ndarray, shape (n_samples, n_terms)
    """
    shape = dict(shape or {})
    names = tuple(terms)
    missing = [s for s in shape_names(names) if s not in shape]
    if missing:
        raise InputError(f"shape parameter(s) {', '.join(missing)} needed but not given")
    out = np.empty((np.shape(state.displacement)[0], len(names)))
    for j, name in enumerate(names):  # filled in place: no list of full-length temporaries
        out[:, j] = get_term(name).basis(state, shape)
    return out


def evaluate(parameters: Mapping, state: StateData) -> np.ndarray:
    """Transmitted force [N] of a model with coefficients and shape values ``parameters``.

    Parameters
    ----------
    parameters : mapping of str to float
        Coefficients by term name plus the shape parameters they need.
    state : StateData
        The state to evaluate on.

    Returns
    -------
    ndarray, shape (n_samples,)
    """
    names = [name for name in parameters if name in TERMS]
    shape = {name: parameters[name] for name in parameters if name in SHAPE_PARAMETERS}
    if not names:
        return np.zeros_like(state.displacement)
    matrix = design_matrix(names, state, shape)
    return matrix @ np.array([parameters[name] for name in names], dtype=float)


def split_parameters(parameters: Mapping) -> tuple:
    """Split a flat mapping into (coefficients, shape values), rejecting unknown names."""
    coefficients, shape = {}, {}
    for name, value in parameters.items():
        if name in TERMS:
            coefficients[name] = float(value)
        elif name in SHAPE_PARAMETERS:
            shape[name] = float(value)
        else:
            valid = ", ".join([*TERMS, *SHAPE_PARAMETERS])
            raise InputError(f"unknown parameter '{name}'; valid names: {valid}")
    missing = [s for s in shape_names(coefficients) if s not in shape]
    if missing:
        raise InputError(f"shape parameter(s) {', '.join(missing)} needed but not given")
    return coefficients, shape
