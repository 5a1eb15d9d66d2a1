"""Bouc-Wen hysteresis as an augmented memory state.

The joint model is

    m y'' + c y' + k y + z = u,
    z' = alpha y' - beta (gamma |y'| |z|^(nu-1) z + delta y' |z|^nu),

with the hysteretic force z [N] an unmeasured state (Eq. 5 of the paper with a
nonlinear memory law).

Identifiability
---------------
Scaling z = s w leaves the measured force unchanged and maps
(alpha, beta gamma, beta delta) to (alpha, s^(nu-1) beta gamma, s^(nu-1) beta delta):
only alpha, the products ``beta_gamma`` = beta gamma [1/m^nu... N^(1-nu)] and
``beta_delta`` = beta delta are identifiable, never beta, gamma and delta
apart.  This module therefore estimates (m, c, k, alpha, beta_gamma, beta_delta)
and reports beta, gamma, delta under the stated normalisation ``beta`` (default
1e3, the benchmark's convention).  alpha and k are told apart only by the
hysteresis: at small amplitude z ~ alpha y, and only k + alpha is identifiable;
the saturating, history-dependent part of z separates them.

Estimation
----------
1. Equation error: the states y, y', y'' are estimated from the displacement by
   high-order central differences (for noise-free, well-sampled data) or taken
   from :mod:`forcestate.estimation`.  For trial (alpha, beta_gamma, beta_delta)
   the memory state z is integrated along the measured displacement (the law is
   rate independent for nu = 1: dz/dy depends on the sign of y' only); m, c, k
   then follow by linear least squares (variable projection), and the three
   nonlinear parameters by ``scipy.optimize.least_squares``.
2. Simulation error: starting from the equation-error estimate, all six
   parameters are refined on the free-run simulation error against the measured
   displacement; the refinement is kept only if it lowers that error.

Simulation
----------
:func:`simulate_boucwen` integrates the model with classical RK4 and a fixed
number of sub-steps per sample, the force interpolated between samples by a
4-point cubic Lagrange polynomial (or given at the sub-step rate directly).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np
from scipy import optimize

from forcestate.errors import InputError
from forcestate.recording import check_sample_rate, check_signal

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
def _z_rate(v, z, alpha, beta_gamma, beta_delta, nu):
    az = abs(z)
    if nu == 1.0:
        return alpha * v - beta_gamma * abs(v) * z - beta_delta * v * az
    power = az ** (nu - 1.0)
    return alpha * v - beta_gamma * abs(v) * power * z - beta_delta * v * power * az


@numba.njit(cache=True)
def _lagrange(force, i, frac):
    n = force.size
    j = min(max(i - 1, 0), n - 4)
    t = i + frac - j
    f0, f1, f2, f3 = force[j], force[j + 1], force[j + 2], force[j + 3]
    return (
        -f0 * (t - 1.0) * (t - 2.0) * (t - 3.0) / 6.0
        + f1 * t * (t - 2.0) * (t - 3.0) / 2.0
        - f2 * t * (t - 1.0) * (t - 3.0) / 2.0
        + f3 * t * (t - 1.0) * (t - 2.0) / 6.0
    )


@numba.njit(cache=True)
def _rhs(y, v, z, u, m, c, k, alpha, bg, bd, nu):
    return v, (u - c * v - k * y - z) / m, _z_rate(v, z, alpha, bg, bd, nu)


@numba.njit(cache=True)
def _integrate(force, dense, prm, dt, substeps, y0, v0, z0):
    # prm = m, c, k, alpha, beta_gamma, beta_delta, nu
    m, c, k, alpha, bg, bd, nu = prm[0], prm[1], prm[2], prm[3], prm[4], prm[5], prm[6]
    n = force.size
    ys = np.empty(n)
    vs = np.empty(n)
    zs = np.empty(n)
    y, v, z = y0, v0, z0
    ys[0], vs[0], zs[0] = y, v, z
    h = dt / substeps
    use_dense = dense.size == 2 * substeps * (n - 1) + 1
    for i in range(n - 1):
        for s in range(substeps):
            if use_dense:
                base = 2 * (i * substeps + s)
                fa, fb, fc = dense[base], dense[base + 1], dense[base + 2]
            else:
                fa = _lagrange(force, i, s / substeps)
                fb = _lagrange(force, i, (s + 0.5) / substeps)
                fc = _lagrange(force, i, (s + 1.0) / substeps)
            k1y, k1v, k1z = _rhs(y, v, z, fa, m, c, k, alpha, bg, bd, nu)
            k2y, k2v, k2z = _rhs(
                y + 0.5 * h * k1y,
                v + 0.5 * h * k1v,
                z + 0.5 * h * k1z,
                fb,
                m,
                c,
                k,
                alpha,
                bg,
                bd,
                nu,
            )
            k3y, k3v, k3z = _rhs(
                y + 0.5 * h * k2y,
                v + 0.5 * h * k2v,
                z + 0.5 * h * k2z,
                fb,
                m,
                c,
                k,
                alpha,
                bg,
                bd,
                nu,
            )
            k4y, k4v, k4z = _rhs(
                y + h * k3y, v + h * k3v, z + h * k3z, fc, m, c, k, alpha, bg, bd, nu
            )
            y += h * (k1y + 2.0 * k2y + 2.0 * k3y + k4y) / 6.0
            v += h * (k1v + 2.0 * k2v + 2.0 * k3v + k4v) / 6.0
            z += h * (k1z + 2.0 * k2z + 2.0 * k3z + k4z) / 6.0
        ys[i + 1], vs[i + 1], zs[i + 1] = y, v, z
    return ys, vs, zs


@numba.njit(cache=True)
def _z_in_time(velocity, dt, alpha, bg, bd, nu, substeps):
    # z' = f(y', z) with y' interpolated between samples (cubic Lagrange)
    n = velocity.size
    zs = np.empty(n)
    z = 0.0
    zs[0] = z
    h = dt / substeps
    for i in range(n - 1):
        for s in range(substeps):
            va = _lagrange(velocity, i, s / substeps)
            vb = _lagrange(velocity, i, (s + 0.5) / substeps)
            vc = _lagrange(velocity, i, (s + 1.0) / substeps)
            k1 = _z_rate(va, z, alpha, bg, bd, nu)
            k2 = _z_rate(vb, z + 0.5 * h * k1, alpha, bg, bd, nu)
            k3 = _z_rate(vb, z + 0.5 * h * k2, alpha, bg, bd, nu)
            k4 = _z_rate(vc, z + h * k3, alpha, bg, bd, nu)
            z += h * (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0
        zs[i + 1] = z
    return zs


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
    y0, v0, z0 = (float(s) for s in initial_state)
    ys, vs, zs = _integrate(
        force, dense, parameters.vector(), 1.0 / sample_rate, substeps, y0, v0, z0
    )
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


@dataclass(frozen=True)
class BoucWenFit:
    """Identified Bouc-Wen model.

    Attributes
    ----------
    parameters : BoucWenParameters
        The adopted estimate.
    equation_error_parameters : BoucWenParameters
        The equation-error estimate (stage 1).
    equation_error_rms : float
        RMS equation residual u - (m y'' + c y' + k y + z) of stage 1 [N].
    simulation_rms_equation : float
        RMS free-run simulation error of the stage-1 model on the estimation record [m].
    simulation_rms : float
        RMS free-run simulation error of the adopted model on the estimation record [m].
    refined : bool
        Whether the simulation-error refinement was adopted.
    normalisation_beta : float
        The beta used to report gamma and delta [1/m].
    warnings : tuple of str
        Anything the user should know.
    """

    parameters: BoucWenParameters
    equation_error_parameters: BoucWenParameters
    equation_error_rms: float
    simulation_rms_equation: float
    simulation_rms: float
    refined: bool
    normalisation_beta: float = 1e3
    warnings: tuple = field(default_factory=tuple)

    def to_dict(self) -> dict:
        return {
            "model": "bouc_wen",
            "parameters": self.parameters.to_dict(self.normalisation_beta),
            "equation_error_parameters": self.equation_error_parameters.to_dict(
                self.normalisation_beta
            ),
            "identifiable": ["m", "c", "k", "alpha", "beta_gamma", "beta_delta"],
            "normalisation": {"beta": self.normalisation_beta, "unit": "1/m"},
            "equation_error_rms": {"value": self.equation_error_rms, "unit": "N"},
            "simulation_rms_equation_error_model": {
                "value": self.simulation_rms_equation,
                "unit": "m",
            },
            "simulation_rms": {"value": self.simulation_rms, "unit": "m"},
            "refined_by_simulation_error": self.refined,
            "warnings": list(self.warnings),
        }

    def summary(self) -> str:
        p = self.parameters
        classic = p.classic(self.normalisation_beta)
        lines = [f"{'parameter':<11} {'value':>14}  unit"]
        for name in PARAMETER_NAMES:
            lines.append(f"{name:<11} {getattr(p, name):14.6g}  {PARAMETER_UNITS[name]}")
        for name in ("gamma", "delta"):
            lines.append(
                f"{name:<11} {classic[name]:14.6g}  (beta normalised to "
                f"{self.normalisation_beta:g} 1/m)"
            )
        lines.append(
            f"equation-error RMS {self.equation_error_rms:.4g} N; simulation RMS "
            f"{self.simulation_rms_equation:.4g} m (equation error) -> {self.simulation_rms:.4g} m"
            f" ({'refined' if self.refined else 'not refined'})"
        )
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def _memory_state(velocity, sample_rate, theta, nu, substeps) -> np.ndarray:
    return _z_in_time(velocity, 1.0 / sample_rate, theta[0], theta[1], theta[2], nu, substeps)


def _equation_residual(theta, force, displacement, velocity, acceleration, used, nu, substeps, fs):
    z = _memory_state(velocity, fs, theta, nu, substeps)
    if not np.all(np.isfinite(z)) or np.max(np.abs(z)) > 1e3 * np.max(np.abs(force)):
        # the trial law diverges: a large, smooth penalty instead of an exception
        return np.full(int(np.sum(used)), 1e3 * float(np.max(np.abs(force)))), np.zeros(3)
    design = np.column_stack([acceleration, velocity, displacement])[used]
    target = (force - z)[used]
    scale = np.sqrt(np.mean(design**2, axis=0))
    coef = np.linalg.lstsq(design / scale, target, rcond=None)[0] / scale
    return target - design @ coef, coef


def _scaled_equation_residual(relative, scale, *args):
    return _equation_residual(relative * scale, *args)[0]


def fit_equation_error(
    force,
    displacement,
    velocity,
    acceleration,
    sample_rate: float,
    *,
    used=None,
    nu: float = 1.0,
    substeps: int = 2,
    starts=None,
) -> tuple:
    """Stage 1: equation-error fit of (m, c, k, alpha, beta_gamma, beta_delta).

    Parameters
    ----------
    force : ndarray, shape (n_samples,)
        u [N].
    displacement, velocity, acceleration : ndarray, shape (n_samples,)
        Estimated states [m], [m/s], [m/s^2].
    sample_rate : float
        fs [Hz].
    used : ndarray of bool, shape (n_samples,), optional
        Samples in the fit (z is integrated over all of them from rest at sample 0).
    nu : float
        Fixed exponent.
    substeps : int
        RK4 steps of z per sample interval (velocity interpolated between samples).
    starts : sequence of (alpha, beta_gamma, beta_delta), optional
        Starting points; by default a small grid scaled to the data.

    Returns
    -------
    parameters : BoucWenParameters
    rms : float
        RMS equation residual [N].
    """
    sample_rate = check_sample_rate(sample_rate)
    force = np.asarray(force, float)
    y = np.asarray(displacement, float)
    v = np.asarray(velocity, float)
    a = np.asarray(acceleration, float)
    used = np.ones(y.size, bool) if used is None else np.asarray(used, bool)
    linear = np.linalg.lstsq(np.column_stack([a, v, y])[used], force[used], rcond=None)[0]
    k_total = abs(linear[2])
    y_amp = float(np.max(np.abs(y[used])))
    if starts is None:
        starts = []
        # dz/dy = alpha - beta_gamma sign(y') z - beta_delta |z|: the products times z
        # compare with alpha when beta_gamma, beta_delta ~ 1 / (displacement amplitude)
        for g in (-1.0, 1.0):
            for d in (-1.0, 1.0):
                starts.append((0.5 * k_total, g / y_amp, d / y_amp))
    best = None
    for start in starts:
        start = np.asarray(start, float)
        scale = np.maximum(np.abs(start), [1.0, 1e-12, 1e-12])
        result = optimize.least_squares(
            _scaled_equation_residual,
            np.ones(3) * np.sign(start + (start == 0)),
            method="lm",
            x_scale=1.0,
            args=(scale, force, y, v, a, used, nu, substeps, sample_rate),
        )
        cost = float(result.cost)
        if best is None or cost < best[0]:
            best = (cost, result.x * scale)
    theta = best[1]
    residual, coef = _equation_residual(theta, force, y, v, a, used, nu, substeps, sample_rate)
    params = BoucWenParameters(
        float(coef[0]), float(coef[1]), float(coef[2]), *(float(t) for t in theta), nu=nu
    )
    return params, float(np.sqrt(np.mean(residual**2)))


def simulation_error(parameters: BoucWenParameters, force, displacement, sample_rate, **options):
    """RMS free-run simulation error [m] of ``parameters`` against a measured displacement."""
    sim = simulate_boucwen(parameters, force, sample_rate, **options)
    return float(np.sqrt(np.mean((sim.displacement - np.asarray(displacement)) ** 2)))


def refine_simulation_error(
    start: BoucWenParameters,
    force,
    displacement,
    sample_rate: float,
    *,
    substeps: int = 4,
    max_evaluations: int = 400,
) -> BoucWenParameters:
    """Stage 2: least squares of the free-run simulation error over all six parameters.

    The parameters are optimised relative to ``start`` (unit scale each); a simulation
    that diverges is given a large residual rather than an exception.
    """
    sample_rate = check_sample_rate(sample_rate)
    force = np.asarray(force, float)
    y = np.asarray(displacement, float)
    base = start.vector()[:6]
    scale = np.where(np.abs(base) > 0, np.abs(base), 1.0)
    big = 10.0 * float(np.sqrt(np.mean(y**2))) + 1.0

    def residual(relative):
        values = base + relative * scale
        if values[0] <= 0:
            return np.full(y.size, big)
        p = BoucWenParameters(*values, nu=start.nu)
        ys, _, _ = _integrate(
            force, np.empty(0), p.vector(), 1.0 / sample_rate, substeps, 0.0, 0.0, 0.0
        )
        out = ys - y
        if not np.all(np.isfinite(out)):
            return np.full(y.size, big)
        return out

    result = optimize.least_squares(
        residual,
        np.zeros(6),
        method="trf",
        x_scale=1.0,
        diff_step=1e-6,
        max_nfev=max_evaluations,
    )
    return BoucWenParameters(*(base + result.x * scale), nu=start.nu)


def identify_boucwen(
    force,
    displacement,
    sample_rate: float,
    *,
    velocity=None,
    acceleration=None,
    nu: float = 1.0,
    difference_order: int = 8,
    refine: bool = True,
    substeps: int = 4,
    normalisation_beta: float = 1e3,
) -> BoucWenFit:
    """Identify a Bouc-Wen oscillator from force and displacement (record from rest).

    Parameters
    ----------
    force : array_like, shape (n_samples,)
        Applied force u [N].
    displacement : array_like, shape (n_samples,)
        Measured displacement y [m]; the record must start from rest (z(0) = 0).
    sample_rate : float
        fs [Hz].
    velocity, acceleration : array_like, shape (n_samples,), optional
        Estimated y' [m/s], y'' [m/s^2] (e.g. from a smoother); by default central
        differences of ``difference_order`` of the displacement (noise-free data).
    nu : float
        Fixed exponent of the law.
    difference_order : int
        Accuracy order of the default differentiation.
    refine : bool
        Run the simulation-error refinement (kept only if it lowers the error).
    substeps : int
        RK4 sub-steps per sample of the simulations.
    normalisation_beta : float
        beta [1/m] used to report gamma and delta.

    Returns
    -------
    BoucWenFit
    """
    sample_rate = check_sample_rate(sample_rate)
    force = check_signal(force, name="force")
    y = check_signal(displacement, name="displacement", length=force.size)
    if velocity is None or acceleration is None:
        v, a = derivatives_from_displacement(y, sample_rate, difference_order)
    else:
        v = check_signal(velocity, name="velocity", length=force.size)
        a = check_signal(acceleration, name="acceleration", length=force.size)
    edge = max(difference_order, 8)
    used = np.zeros(y.size, bool)
    used[edge:-edge] = True
    first, eq_rms = fit_equation_error(force, y, v, a, sample_rate, used=used, nu=nu)
    warnings = []
    try:
        sim_first = simulation_error(first, force, y, sample_rate, substeps=substeps)
    except InputError:
        sim_first = float("inf")
    adopted, sim_rms, refined = first, sim_first, False
    if refine:
        second = refine_simulation_error(first, force, y, sample_rate, substeps=substeps)
        sim_second = simulation_error(second, force, y, sample_rate, substeps=substeps)
        if sim_second < sim_first:
            adopted, sim_rms, refined = second, sim_second, True
        else:
            warnings.append("simulation-error refinement did not improve; kept stage 1")
    if not np.isfinite(sim_rms):
        warnings.append("the identified model diverges in simulation")
    return BoucWenFit(
        adopted, first, eq_rms, sim_first, sim_rms, refined, normalisation_beta, tuple(warnings)
    )
