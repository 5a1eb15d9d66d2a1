"""Simulation-error refinement of an identified model.

The force-state (equation-error) fit minimises the force residual F - M x'' - F_T on
estimated states.  What a user of the model sees is the free-run displacement error
when the model is driven by the measured force.  :func:`refine_simulation` starts from
the equation-error model and minimises

    sum_k (x_sim[k] - x_m[k])^2,   k >= skip_samples,

over the model's coefficients (and the mass, unless it is fixed) with
``scipy.optimize.least_squares`` (trust-region reflective, bounded).  The simulation
uses a fixed RK4 sub-step (``substeps`` per sample) and band-limited force interpolation,
so the error is a smooth function of the parameters and its finite-difference Jacobian
is meaningful.  Shape parameters (x_db, p, v_s) stay fixed, except the Bouc-Wen
law's ``beta_gamma`` and ``beta_delta``, which are refined with the coefficients (the
hysteresis is what the simulation error sees best); a model with the ``boucwen`` term is
simulated by :func:`forcestate.memory.boucwen_sim.simulate_hysteretic`.

Guards
------
- Each parameter is bounded to within a factor ``bound_factor`` of its start (the mass
  stays positive); coefficients that start at zero get an absolute band.
- A simulation that leaves ``divergence_multiple`` times the largest measured |x| is
  stopped; its remaining samples count as that bound, so an unstable trial step is
  expensive for the optimiser and never crashes it.
- A refined model whose error is not below the start's is discarded (the start is
  returned with ``improved=False``); the start itself may be unstable, in which case its
  error is reported as infinite.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from forcestate.errors import InputError
from forcestate.model import IdentifiedModel, Parameter
from forcestate.recording import check_sample_rate, check_signal
from forcestate.simulate import bandlimited_upsample
from forcestate.terms import SHAPE_PARAMETERS

REFINED_SHAPES = ("beta_gamma", "beta_delta")  # the Bouc-Wen law is refined with its alpha

DEFAULT_SUBSTEPS = 16
DEFAULT_BOUND_FACTOR = 10.0
DEFAULT_DIVERGENCE_MULTIPLE = 10.0


@dataclass(frozen=True)
class Refinement:
    """Result of a simulation-error refinement.

    Attributes
    ----------
    start : IdentifiedModel
        The equation-error model the refinement started from.
    model : IdentifiedModel
        The refined model (equal to ``start`` when ``improved`` is False).
    names : tuple of str
        The adjusted parameters, in optimiser order.
    rms_start, rms_refined : float
        RMS free-run displacement error on the estimation data [m] (inf when unstable).
    improved : bool
        Whether the refined model was kept.
    n_evaluations : int
        Simulations the optimiser ran (without the Jacobian's).
    status : int
        ``least_squares`` status code.
    message : str
        ``least_squares`` message.
    skip_samples : int
        Leading samples left out of the error (initial transient).
    options : dict
        Substeps, interpolation, bounds used.
    """

    start: IdentifiedModel
    model: IdentifiedModel
    names: tuple
    rms_start: float
    rms_refined: float
    improved: bool
    n_evaluations: int
    status: int
    message: str
    skip_samples: int
    options: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "method": "simulation",
            "names": list(self.names),
            "equation_error": {
                **self.start.to_dict(),
                "rms_simulation_error": {"value": self.rms_start, "unit": "m"},
            },
            "simulation_error": {
                **self.model.to_dict(),
                "rms_simulation_error": {"value": self.rms_refined, "unit": "m"},
            },
            "improved": self.improved,
            "n_evaluations": self.n_evaluations,
            "status": self.status,
            "message": self.message,
            "skip_samples": self.skip_samples,
            "options": dict(self.options),
        }

    def summary(self) -> str:
        """Both fits side by side with their free-run errors."""
        lines = [f"{'parameter':<10} {'equation error':>15} {'simulation error':>17}  unit"]
        start, refined = self.start, self.model
        rows = [(start.mass, refined.mass)] + [
            (p, refined.parameters[name]) for name, p in start.parameters.items()
        ]
        for a, b in rows:
            mark = "" if a.name in self.names else "  (fixed)"
            lines.append(f"{a.name:<10} {a.value:15.6g} {b.value:17.6g}  {a.unit}{mark}")
        lines.append(
            f"RMS free-run displacement error on the estimation data: "
            f"{self.rms_start:.4g} m (equation error) -> {self.rms_refined:.4g} m "
            f"(simulation error){'' if self.improved else ', refinement not kept'}"
        )
        return "\n".join(lines)


def _with_values(model: IdentifiedModel, names, values, fixed_mass: bool) -> IdentifiedModel:
    """A copy of ``model`` with the parameters ``names`` set to ``values``."""
    updates = dict(zip(names, (float(v) for v in values), strict=True))
    mass = model.mass
    if "mass" in updates:
        mass = Parameter("mass", updates.pop("mass"), "kg", fixed=fixed_mass)
    parameters = {
        name: Parameter(name, updates[name], p.unit, fixed=p.fixed) if name in updates else p
        for name, p in model.parameters.items()
    }
    return IdentifiedModel(mass, parameters, model.terms)


def _bounds(start: np.ndarray, names, factor: float, scale: np.ndarray):
    """Lower and upper bounds of each parameter around its start (see module notes)."""
    low = np.empty_like(start)
    high = np.empty_like(start)
    for i, (name, value) in enumerate(zip(names, start, strict=True)):
        if name == "mass":
            low[i], high[i] = value / factor, value * factor
        else:
            width = factor * abs(value) + scale[i]
            low[i], high[i] = value - width, value + width
    return low, high


def refine_simulation(
    model: IdentifiedModel,
    force,
    displacement,
    sample_rate: float,
    *,
    fit_mass: bool | None = None,
    initial_displacement: float | None = None,
    initial_velocity: float = 0.0,
    skip_samples: int | None = None,
    substeps: int = DEFAULT_SUBSTEPS,
    interpolation: str = "bandlimited",
    upsample: int = 8,
    bound_factor: float = DEFAULT_BOUND_FACTOR,
    divergence_multiple: float = DEFAULT_DIVERGENCE_MULTIPLE,
    max_evaluations: int = 60,
    friction_velocity: float = 1e-5,
) -> Refinement:
    """Minimise the free-run displacement error of a model on estimation data.

    Parameters
    ----------
    model : IdentifiedModel
        The equation-error model (the start).
    force : array_like, shape (n_samples,)
        Measured applied force F [N] of the estimation data.
    displacement : array_like, shape (n_samples,)
        Measured displacement x_m [m] of the same record.
    sample_rate : float
        Sample rate fs [Hz].
    fit_mass : bool, optional
        Adjust the mass too; default: when the model's mass is not marked fixed.
    initial_displacement, initial_velocity : float, optional
        x(0) [m] (default x_m[0]) and x'(0) [m/s] of every simulation.
    skip_samples : int, optional
        Leading samples left out of the error; default 2 % of the record, at least 50.
    substeps : int
        Fixed RK4 sub-steps per sample.
    interpolation : str
        Force interpolation between samples (see :func:`forcestate.simulate.simulate`).
    upsample : int
        Fine samples per sample of the band-limited force (computed once, reused by
        every simulation of the refinement).
    bound_factor : float
        Each parameter stays within this factor of its start (see module notes).
    divergence_multiple : float
        A simulation is stopped beyond this multiple of max |x_m|.
    max_evaluations : int
        Budget of ``least_squares`` function evaluations.
    friction_velocity : float
        Regularisation velocity of sign(x') [m/s] for friction terms.

    Returns
    -------
    Refinement
    """
    sample_rate, force, measured = _checked_record(force, displacement, sample_rate, bound_factor)
    if fit_mass is None:
        fit_mass = not model.mass.fixed
    skip_samples = _checked_skip_samples(skip_samples, force.size)
    x0 = float(measured[0] if initial_displacement is None else initial_displacement)
    names = _free_names(model, fit_mass)
    start = _start_vector(model, names)
    target = measured[skip_samples:]
    bound = _divergence_bound(measured, divergence_multiple)
    options = {
        "substeps": int(substeps),
        "interpolation": interpolation,
        "upsample": int(upsample),
        "bound_factor": bound_factor,
        "divergence_bound": bound,
    }
    simulation_options = _simulation_options(
        force,
        initial_displacement=x0,
        initial_velocity=initial_velocity,
        friction_velocity=friction_velocity,
        substeps=substeps,
        interpolation=interpolation,
        upsample=upsample,
        divergence_bound=bound,
    )
    run = _error_function(
        model, names, force, sample_rate, target, skip_samples, bound, simulation_options
    )
    rms_start = _rms_error(run(start), bound)
    solution = _fit_simulation_error(run, start, names, measured, bound_factor, max_evaluations)
    rms_refined = _rms_error(run(solution.x), bound)
    return _refinement(
        model, names, fit_mass, solution, rms_start, rms_refined, skip_samples, options
    )


def _checked_record(force, displacement, sample_rate: float, bound_factor: float):
    """Checked sample rate [Hz], force [N] and measured displacement [m] of the record.

    Also refuses a record of fewer than 20 samples and a ``bound_factor`` not above 1.
    """
    sample_rate = check_sample_rate(sample_rate)
    force = check_signal(force, name="force")
    measured = check_signal(displacement, name="displacement", length=force.size)
    if force.size < 20:
        raise InputError("simulation-error refinement needs at least 20 samples")
    if not bound_factor > 1.0:
        raise InputError(f"bound_factor must exceed 1, got {bound_factor}")
    return sample_rate, force, measured


def _checked_skip_samples(skip_samples: int | None, n_samples: int) -> int:
    """Leading samples left out of the error: default 2 % of the record, at least 50."""
    if skip_samples is None:
        skip_samples = max(50, n_samples // 50)
    skip_samples = int(skip_samples)
    if not 0 <= skip_samples < n_samples - 10:
        raise InputError(f"skip_samples {skip_samples} leaves too few samples")
    return skip_samples


def _free_names(model: IdentifiedModel, fit_mass: bool) -> list:
    """The adjusted parameters in optimiser order: the mass (if fitted), then every free
    coefficient and refined shape parameter of the model."""
    names = (["mass"] if fit_mass else []) + [
        name
        for name, p in model.parameters.items()
        if (name not in SHAPE_PARAMETERS or name in REFINED_SHAPES) and not p.fixed
    ]
    if not names:
        raise InputError("the model has no free parameter to refine")
    return names


def _start_vector(model: IdentifiedModel, names) -> np.ndarray:
    """The model's values of ``names`` (mass [kg] included) as the optimiser's start."""
    values = model.values()
    return np.array([model.mass.value if n == "mass" else values[n] for n in names])


def _divergence_bound(measured: np.ndarray, divergence_multiple: float) -> float:
    """|x| [m] beyond which a simulation is stopped: a multiple of max |x_m|."""
    bound = divergence_multiple * float(np.max(np.abs(measured)))
    if not bound > 0:
        raise InputError("the measured displacement is zero; nothing to refine against")
    return bound


def _simulation_options(
    force: np.ndarray,
    *,
    initial_displacement: float,
    initial_velocity: float,
    friction_velocity: float,
    substeps: int,
    interpolation: str,
    upsample: int,
    divergence_bound: float,
) -> dict:
    """Keyword arguments of every simulation of the refinement (fixed RK4 sub-steps; the
    band-limited force [N] upsampled once and reused)."""
    factor = int(upsample) if interpolation == "bandlimited" else 1
    drive = bandlimited_upsample(force, factor) if factor > 1 else None
    return {
        "initial_displacement": initial_displacement,
        "initial_velocity": initial_velocity,
        "friction_velocity": friction_velocity,
        "min_substeps": substeps,
        "max_substeps": substeps,
        "interpolation": interpolation,
        "upsample": factor,
        "divergence_bound": divergence_bound,
        "drive": drive,
    }


def _error_function(
    model: IdentifiedModel,
    names,
    force: np.ndarray,
    sample_rate: float,
    target: np.ndarray,
    skip_samples: int,
    bound: float,
    simulation_options: dict,
):
    """The free-run displacement error x_sim[k] - x_m[k] [m], k >= skip_samples, as a
    function of the parameter vector; a non-positive mass or a diverged (nan) sample
    counts as ``bound``."""
    from forcestate.freerun import simulator_for

    integrator = simulator_for(model.parameters)

    def run(vector):
        trial = _with_values(model, names, vector, fixed_mass=False)
        mass = trial.mass.value
        if not mass > 0:
            return np.full(target.size, bound)
        sim = integrator(trial.values(), mass, force, sample_rate, **simulation_options)
        return np.nan_to_num(sim.displacement[skip_samples:] - target, nan=bound)

    return run


def _rms_error(error: np.ndarray, bound: float) -> float:
    """RMS of a free-run error [m]; inf when any sample reached the divergence bound."""
    value = float(np.sqrt(np.mean(error**2)))
    return float("inf") if np.any(np.abs(error) >= bound) else value


def _fit_simulation_error(
    run, start: np.ndarray, names, measured: np.ndarray, bound_factor: float, max_evaluations
):
    """Bounded trust-region least squares of the free-run error from ``start``."""
    # the optimiser sees the error relative to the measured RMS amplitude, so its
    # (absolute) gradient tolerance means the same for any units of x
    x_rms = float(np.sqrt(np.mean(measured**2)))

    def relative(vector):
        return run(vector) / x_rms

    scale = np.where(start != 0, np.abs(start), 1e-3 * x_rms)
    low, high = _bounds(start, names, bound_factor, scale)
    return least_squares(
        relative,
        start,
        bounds=(low, high),
        x_scale=scale,
        diff_step=1e-6,
        method="trf",
        max_nfev=max_evaluations,
        xtol=1e-10,
        ftol=1e-10,
    )


def _refinement(
    model, names, fit_mass, solution, rms_start, rms_refined, skip_samples, options
) -> Refinement:
    """The result: the refined model if its error is below the start's, else the start."""
    improved = rms_refined < rms_start
    refined = _with_values(model, names, solution.x, fixed_mass=not fit_mass) if improved else model
    return Refinement(
        start=model,
        model=refined,
        names=tuple(names),
        rms_start=rms_start,
        rms_refined=rms_refined if improved else rms_start,
        improved=bool(improved),
        n_evaluations=int(solution.nfev),
        status=int(solution.status),
        message=str(solution.message),
        skip_samples=skip_samples,
        options=options,
    )
