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
The integrator and the parameter container live in :mod:`forcestate.memory.boucwen_sim`
and are re-exported here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import optimize

from forcestate.errors import InputError
from forcestate.memory.boucwen_sim import (
    PARAMETER_NAMES,
    PARAMETER_UNITS,
    BoucWenParameters,
    BoucWenSimulation,
    derivatives_from_displacement,
    periodic_dense_force,
    simulate_boucwen,
)
from forcestate.memory.boucwen_state import z_in_time_kernel
from forcestate.model import IdentifiedModel
from forcestate.recording import check_sample_rate, check_signal

__all__ = [
    "PARAMETER_NAMES",
    "PARAMETER_UNITS",
    "BoucWenFit",
    "BoucWenParameters",
    "BoucWenSimulation",
    "derivatives_from_displacement",
    "fit_equation_error",
    "identify_boucwen",
    "periodic_dense_force",
    "refine_simulation_error",
    "simulate_boucwen",
    "simulation_error",
]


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
    warnings: tuple[str, ...] = field(default_factory=tuple)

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
    return z_in_time_kernel(velocity, 1.0 / sample_rate, theta[0], theta[1], theta[2], nu, substeps)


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
        out = simulate_boucwen(p, force, sample_rate, substeps=substeps).displacement - y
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


# --- the offer of ``forcestate memory`` -------------------------------------------------

HYSTERESIS_TERMS = "k1,b1,boucwen"


@dataclass(frozen=True)
class HysteresisOffer:
    """A Bouc-Wen model offered when the memory analysis finds rate-independent hysteresis.

    Attributes
    ----------
    file : str
        The record it was fitted to (the test of largest displacement amplitude).
    model : IdentifiedModel
        Equation-error fit of ``k1,b1,boucwen`` (the Bouc-Wen shape by variable
        projection); mass as given to the analysis, or fitted.
    rms_residual : float
        RMS equation residual of that fit [N].
    command : str
        The ``forcestate identify`` command that fits it and refines it by the
        simulation error.
    """

    file: str
    model: IdentifiedModel
    rms_residual: float
    command: str

    def to_dict(self) -> dict:
        return {
            "file": self.file,
            **self.model.to_dict(),
            "rms_equation_residual": {"value": self.rms_residual, "unit": "N"},
            "command": self.command,
        }

    def summary(self) -> str:
        values = ", ".join(
            f"{name} {p.value:.6g} {p.unit}" for name, p in self.model.parameters.items()
        )
        return (
            f"rate-independent hysteresis: Bouc-Wen model offered (equation error on "
            f"{self.file}): mass {self.model.mass.value:.6g} kg, {values}; "
            f"RMS residual {self.rms_residual:.4g} N\n"
            f"  refine it by the simulation error with: {self.command}"
        )


def offer_hysteresis_model(analysis, recordings, *, mass: float | None = None):
    """The Bouc-Wen offer of a memory analysis whose verdict is ``hysteretic``.

    Parameters
    ----------
    analysis : MemoryAnalysis
        The analysis of ``recordings``.
    recordings : sequence of Recording
        The same records, in the same order.
    mass : float, optional
        The mass given to the analysis [kg]; None fits it.

    Returns
    -------
    HysteresisOffer or None
        None unless ``analysis.kind == "hysteretic"``.
    """
    from forcestate.pipeline import identify

    if analysis.kind != "hysteretic":
        return None
    index = int(np.argmax([test.amplitude for test in analysis.tests]))
    recording = recordings[index]
    result = identify(
        recording,
        mass=mass,
        fit_mass=mass is None,
        terms=HYSTERESIS_TERMS,
        uncertainty=False,
    )
    name = analysis.tests[index].file
    how = "--fit-mass" if mass is None else f"--mass {mass:g}"
    refine = " --refine simulation" if recording.displacement is not None else ""
    command = f"forcestate identify {name} {how} --terms {HYSTERESIS_TERMS}{refine} --json MODEL"
    return HysteresisOffer(name, result.model, float(result.fit.rms_residual), command)
