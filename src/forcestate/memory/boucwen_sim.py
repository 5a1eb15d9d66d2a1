"""Bouc-Wen oscillator simulation: numba RK4 integrator of the augmented memory state.

The model is

    m y'' + c y' + k y + z = u,
    z' = alpha y' - beta (gamma |y'| |z|^(nu-1) z + delta y' |z|^nu),

with the hysteretic force z [N] an unmeasured state.  Only alpha and the products
beta gamma, beta delta are identifiable (see :mod:`forcestate.memory.hysteresis`), so the
parameters are stored as (m, c, k, alpha, beta_gamma, beta_delta, nu).

One compiled RK4 kernel (:func:`integrate_kernel`) integrates both forms: the
(m, c, k, z) form of :func:`simulate_boucwen` and the registry form M x'' + F_T + alpha w of
:func:`simulate_hysteretic`.  :func:`simulate_boucwen` integrates the model with a fixed
number of sub-steps per sample, the force interpolated between samples by a
4-point cubic Lagrange polynomial (or given at the half-sub-step rate directly).
:func:`derivatives_from_displacement` gives high-order central-difference states of
noise-free data.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from forcestate.errors import InputError
from forcestate.memory.boucwen_state import hysteretic_rate
from forcestate.recording import check_sample_rate, check_signal
from forcestate.signals import cubic_lagrange
from forcestate.simulate import _force_kernel

PARAMETER_NAMES = ("m", "c", "k", "alpha", "beta_gamma", "beta_delta")
PARAMETER_UNITS = {
    "m": "kg",
    "c": "N s/m",
    "k": "N/m",
    "alpha": "N/m",
    "beta_gamma": "1/m",
    "beta_delta": "1/m",
    "beta": "1/m",
    "gamma": "1",
    "delta": "1",
    "nu": "1",
}


@numba.njit(cache=True)
def _rhs(x, v, w, f, mass, prm, alpha, bg, bd, nu):
    a = (f - _force_kernel(x, v, 0.0, prm) - alpha * w) / mass
    return v, a, hysteretic_rate(v, w, 1.0, bg, bd, nu)


@numba.njit(cache=True)
def _drive_at(drive, dense, i, s, substeps, use_dense):
    if use_dense:
        base = 2 * (i * substeps + s)
        return dense[base], dense[base + 1], dense[base + 2]
    a = cubic_lagrange(drive, i, s / substeps)
    b = cubic_lagrange(drive, i, (s + 0.5) / substeps)
    return a, b, cubic_lagrange(drive, i, (s + 1.0) / substeps)


@numba.njit(cache=True)
def integrate_kernel(drive, dense, mass, prm, law, dt, substeps, start, bound):
    """RK4 of M x'' + F_T(x, x') + alpha w = F, w' = x' - bg |x'| |w|^(nu-1) w - bd x' |w|^nu.

    ``prm`` is the simulator's packed force-state vector (:func:`pack_parameters`),
    ``law`` = (alpha [N/m], bg, bd, nu), ``start`` = (x0, v0, w0); the force is the
    cubic interpolation of ``drive`` or, when it has 2 substeps (n - 1) + 1 values,
    ``dense`` at every half sub-step.  Past ``bound`` on |x| the rest is NaN.
    """
    alpha, bg, bd, nu = law[0], law[1], law[2], law[3]
    n = drive.size
    xs = np.empty(n)
    vs = np.empty(n)
    ws = np.empty(n)
    x, v, w = start[0], start[1], start[2]
    xs[0], vs[0], ws[0] = x, v, w
    h = dt / substeps
    use_dense = dense.size == 2 * substeps * (n - 1) + 1
    for i in range(n - 1):
        for s in range(substeps):
            fa, fb, fc = _drive_at(drive, dense, i, s, substeps, use_dense)
            k1x, k1v, k1w = _rhs(x, v, w, fa, mass, prm, alpha, bg, bd, nu)
            k2x, k2v, k2w = _rhs(
                x + 0.5 * h * k1x,
                v + 0.5 * h * k1v,
                w + 0.5 * h * k1w,
                fb,
                mass,
                prm,
                alpha,
                bg,
                bd,
                nu,
            )
            k3x, k3v, k3w = _rhs(
                x + 0.5 * h * k2x,
                v + 0.5 * h * k2v,
                w + 0.5 * h * k2w,
                fb,
                mass,
                prm,
                alpha,
                bg,
                bd,
                nu,
            )
            k4x, k4v, k4w = _rhs(
                x + h * k3x, v + h * k3v, w + h * k3w, fc, mass, prm, alpha, bg, bd, nu
            )
            x += h * (k1x + 2.0 * k2x + 2.0 * k3x + k4x) / 6.0
            v += h * (k1v + 2.0 * k2v + 2.0 * k3v + k4v) / 6.0
            w += h * (k1w + 2.0 * k2w + 2.0 * k3w + k4w) / 6.0
        xs[i + 1], vs[i + 1], ws[i + 1] = x, v, w
        if not abs(x) <= bound:
            xs[i + 1 :] = np.nan
            vs[i + 1 :] = np.nan
            ws[i + 1 :] = np.nan
            break
    return xs, vs, ws


def _check_positive(value: float, name: str) -> float:
    value = float(value)
    if not np.isfinite(value) or value <= 0.0:
        raise InputError(f"{name} must be finite and positive, got {value!r}")
    return value


@dataclass(frozen=True)
class BoucWenParameters:
    """Parameters of m y'' + c y' + k y + z = u with a Bouc-Wen memory state z.

    Attributes
    ----------
    m : float
        Mass [kg].
    c : float
        Viscous damping [N s/m].
    k : float
        Linear stiffness [N/m].
    alpha : float
        Initial hysteretic stiffness dz/dy at z = 0 [N/m].
    beta_gamma, beta_delta : float
        The identifiable products beta gamma and beta delta [N^(1-nu)/m].
    nu : float
        Exponent of the law (1 for the benchmark), fixed.
    """

    m: float
    c: float
    k: float
    alpha: float
    beta_gamma: float
    beta_delta: float
    nu: float = 1.0

    def vector(self) -> np.ndarray:
        """(m, c, k, alpha, beta_gamma, beta_delta, nu), shape (7,)."""
        return np.array(
            [self.m, self.c, self.k, self.alpha, self.beta_gamma, self.beta_delta, self.nu]
        )

    @classmethod
    def from_classic(cls, m, c, k, alpha, beta, gamma, delta, nu=1.0) -> BoucWenParameters:
        """From the textbook (alpha, beta, gamma, delta) form."""
        return cls(m, c, k, alpha, beta * gamma, beta * delta, nu)

    def classic(self, beta: float = 1e3) -> dict:
        """beta, gamma, delta under the normalisation ``beta`` (only products are identifiable)."""
        return {
            "beta": float(beta),
            "gamma": self.beta_gamma / beta,
            "delta": self.beta_delta / beta,
        }

    def to_dict(self, beta: float = 1e3) -> dict:
        values = {name: getattr(self, name) for name in (*PARAMETER_NAMES, "nu")}
        values.update(self.classic(beta))
        return {
            name: {"value": float(value), "unit": PARAMETER_UNITS[name]}
            for name, value in values.items()
        }


@dataclass(frozen=True)
class BoucWenSimulation:
    """Free-run response of a Bouc-Wen oscillator.

    Attributes
    ----------
    displacement, velocity : ndarray, shape (n_samples,)
        y [m] and y' [m/s].
    hysteretic_force : ndarray, shape (n_samples,)
        z [N].
    sample_rate : float
        fs [Hz].
    """

    displacement: np.ndarray
    velocity: np.ndarray
    hysteretic_force: np.ndarray
    sample_rate: float


def _packed(parameters: BoucWenParameters, initial_state) -> tuple:
    """(prm, law, start) of :func:`integrate_kernel` for the (m, c, k, z) form.

    With z = alpha w, z' = alpha y' - bg |y'| |z|^(nu-1) z - bd y' |z|^nu is the kernel's
    w law with bg |alpha|^(nu-1) and bd |alpha|^(nu-1) sign(alpha) (the same values at
    nu = 1, alpha > 0); with alpha = 0, z stays at rest.
    """
    from forcestate.simulate import pack_parameters

    y0, v0, z0 = (float(s) for s in initial_state)
    alpha = float(parameters.alpha)
    if alpha == 0.0 and z0 != 0.0:
        raise InputError("z(0) must be 0 when alpha is 0 (the hysteretic force stays at rest)")
    nu = float(parameters.nu)
    scale = abs(alpha) ** (nu - 1.0) if alpha != 0.0 else 0.0
    law = np.array(
        [alpha, parameters.beta_gamma * scale, parameters.beta_delta * scale * np.sign(alpha), nu]
    )
    prm = pack_parameters({"k1": float(parameters.k), "b1": float(parameters.c)}, 1e-5)
    start = np.array([y0, v0, z0 / alpha if alpha != 0.0 else 0.0])
    return prm, law, start


def simulate_boucwen(
    parameters: BoucWenParameters,
    force,
    sample_rate: float,
    *,
    substeps: int = 8,
    initial_state=(0.0, 0.0, 0.0),
    dense_force=None,
) -> BoucWenSimulation:
    """Integrate m y'' + c y' + k y + z = u with the Bouc-Wen law (RK4, fixed sub-steps).

    Parameters
    ----------
    parameters : BoucWenParameters
        The model.
    force : array_like, shape (n_samples,)
        Applied force u [N] at the samples.
    sample_rate : float
        fs [Hz].
    substeps : int
        RK4 steps per sample interval.
    initial_state : (float, float, float)
        y(0) [m], y'(0) [m/s], z(0) [N].
    dense_force : array_like, shape (2 * substeps * (n_samples - 1) + 1,), optional
        The force at every half sub-step (e.g. a band-limited interpolation of a
        periodic input); otherwise cubic Lagrange interpolation of ``force``.

    Returns
    -------
    BoucWenSimulation
    """
    sample_rate = check_sample_rate(sample_rate)
    force = check_signal(force, name="force")
    if force.size < 4:
        raise InputError("the force needs at least 4 samples")
    substeps = int(substeps)
    if substeps < 1:
        raise InputError(f"substeps must be at least 1, got {substeps}")
    _check_positive(parameters.m, "mass m")
    dense = np.empty(0) if dense_force is None else np.asarray(dense_force, dtype=float)
    if dense.size and dense.size != 2 * substeps * (force.size - 1) + 1:
        raise InputError("dense_force must have 2 * substeps * (n_samples - 1) + 1 samples")
    prm, law, start = _packed(parameters, initial_state)
    ys, vs, ws = integrate_kernel(
        force, dense, float(parameters.m), prm, law, 1.0 / sample_rate, substeps, start, np.inf
    )
    zs = parameters.alpha * ws
    return BoucWenSimulation(ys, vs, zs, sample_rate)


def periodic_dense_force(force, substeps: int, periods: int) -> np.ndarray:
    """Band-limited (FFT) interpolation of one period of a periodic force, repeated.

    Returns the force at every half sub-step of ``periods`` periods, the layout
    :func:`simulate_boucwen` expects for ``dense_force`` with ``np.tile(force, periods)``.
    """
    force = np.asarray(force, dtype=float)
    n = force.size
    factor = 2 * int(substeps)
    spectrum = np.fft.rfft(force)
    fine = np.fft.irfft(spectrum, n * factor) * factor
    return np.tile(fine, int(periods))[: factor * (n * int(periods) - 1) + 1]


def derivatives_from_displacement(displacement, sample_rate: float, order: int = 8) -> tuple:
    """Velocity and acceleration by central differences of high ``order`` (noise-free data).

    Parameters
    ----------
    displacement : ndarray, shape (n_samples,)
        y [m].
    sample_rate : float
        fs [Hz].
    order : int
        Even accuracy order of the stencils (2..12).

    Returns
    -------
    velocity, acceleration : ndarray, shape (n_samples,)
        [m/s], [m/s^2]; the first and last ``order // 2`` samples use one-sided copies
        and should be discarded.
    """
    sample_rate = check_sample_rate(sample_rate)
    if order % 2 or not 2 <= order <= 12:
        raise InputError(f"order must be even, 2..12, got {order}")
    y = np.asarray(displacement, dtype=float)
    half = order // 2
    offsets = np.arange(-half, half + 1)
    vandermonde = np.vander(offsets, increasing=True).T.astype(float)
    weights = []
    for derivative in (1, 2):
        rhs = np.zeros(offsets.size)
        rhs[derivative] = float(np.prod(np.arange(1, derivative + 1)))
        weights.append(np.linalg.solve(vandermonde, rhs))
    padded = np.pad(y, half, mode="edge")
    out = []
    for derivative, w in zip((1, 2), weights, strict=True):
        values = np.convolve(padded, w[::-1], mode="valid") * sample_rate**derivative
        out.append(values)
    return out[0], out[1]


# --- IdentifiedModel with the registry's ``boucwen`` term -------------------------------

HYSTERESIS_TERM = "boucwen"
HYSTERESIS_SHAPES = ("beta_gamma", "beta_delta")
DEFAULT_HYSTERESIS_SUBSTEPS = 8


def is_hysteretic(parameters) -> bool:
    """True when a parameter mapping (or model values) holds the ``boucwen`` term."""
    return HYSTERESIS_TERM in parameters


def simulate_hysteretic(
    parameters: dict,
    mass: float,
    force,
    sample_rate: float,
    *,
    initial_displacement: float = 0.0,
    initial_velocity: float = 0.0,
    friction_velocity: float = 1e-5,
    min_substeps: int = DEFAULT_HYSTERESIS_SUBSTEPS,
    max_substeps: int | None = None,
    interpolation: str = "cubic",
    upsample: int = 8,
    divergence_bound: float | None = None,
    drive: np.ndarray | None = None,
):
    """Free-run simulation of M x'' + F_T(x, x') + alpha w = F with the Bouc-Wen state w.

    The same call as :func:`forcestate.simulate.simulate` for a parameter mapping with
    the ``boucwen`` term (coefficient alpha [N/m], shapes ``beta_gamma``, ``beta_delta``
    [1/m]); the other terms are evaluated by the simulator's compiled force kernel.  The
    integrator is classical RK4 with a fixed sub-step: ``max(min_substeps, 8)`` steps a
    sample (``max_substeps`` is accepted for the common signature and not needed: the
    sub-step is fixed), the force cubic between samples of the (band-limited, with
    ``interpolation="bandlimited"``) drive.  w starts at rest (w(0) = 0).

    Returns
    -------
    Simulation
        ``memory_state`` holds w [m]; ``transmitted_force`` includes alpha w.
    """
    from forcestate.simulate import (
        INTERPOLATIONS,
        Simulation,
        _transmitted_series,
        bandlimited_upsample,
        pack_parameters,
    )

    sample_rate = check_sample_rate(sample_rate)
    force = check_signal(force, name="force")
    mass = _check_positive(mass, "mass")
    if "kappa" in parameters:
        raise InputError("the boucwen and kappa memory terms are not simulated together")
    if interpolation not in INTERPOLATIONS:
        raise InputError(f"interpolation must be one of {', '.join(INTERPOLATIONS)}")
    rest = {
        name: value
        for name, value in parameters.items()
        if name != HYSTERESIS_TERM and name not in HYSTERESIS_SHAPES
    }
    missing = [name for name in HYSTERESIS_SHAPES if name not in parameters]
    if missing:
        raise InputError(f"the boucwen term needs {', '.join(missing)}")
    prm = pack_parameters(rest, friction_velocity)
    alpha = float(parameters[HYSTERESIS_TERM])
    bg, bd = (float(parameters[name]) for name in HYSTERESIS_SHAPES)
    factor = int(upsample) if interpolation == "bandlimited" else 1
    if drive is None or factor == 1:
        drive = bandlimited_upsample(force, factor) if factor > 1 else force
    elif np.shape(drive) != ((force.size - 1) * factor + 1,):
        raise InputError(f"drive must have {(force.size - 1) * factor + 1} samples")
    steps = max(1, -(-max(int(min_substeps), DEFAULT_HYSTERESIS_SUBSTEPS) // factor))
    bound = np.inf if divergence_bound is None else float(divergence_bound)
    xs, vs, ws = integrate_kernel(
        np.ascontiguousarray(drive, dtype=float),
        np.empty(0),
        mass,
        prm,
        np.array([alpha, bg, bd, 1.0]),
        1.0 / (sample_rate * factor),
        steps,
        np.array([float(initial_displacement), float(initial_velocity), 0.0]),
        bound,
    )
    xs, vs, ws = xs[::factor], vs[::factor], ws[::factor]
    if not np.all(np.isfinite(xs)) and divergence_bound is None:
        raise InputError("the simulation diverged (unstable model or too large a force)")
    ft = _transmitted_series(xs, vs, np.zeros_like(xs), prm) + alpha * ws
    return Simulation(
        sample_rate=sample_rate,
        force=force,
        displacement=xs,
        velocity=vs,
        acceleration=(force - ft) / mass,
        transmitted_force=ft,
        memory_state=ws,
        mass=mass,
        parameters=dict(parameters),
        friction_velocity=friction_velocity,
        substeps=np.full(xs.size, steps * factor),
    )
