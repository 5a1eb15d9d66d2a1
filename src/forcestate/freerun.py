"""Free-run simulation of identified models: the initial state, then the integrator.

An identified model is tested by how well it reproduces measured motion when driven by
a measured force.  :func:`simulate_model` runs :func:`forcestate.simulate.simulate` on
an :class:`~forcestate.model.IdentifiedModel`, with the force interpolated band-limited
between samples by default, from rest or from an initial state fitted to the first
samples of a measured displacement (:func:`initial_state_from_displacement`).  A model
with the ``boucwen`` hysteresis term runs on the Bouc-Wen integrator
(:func:`simulator_for`); its memory state starts at rest.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from forcestate.errors import InputError
from forcestate.recording import check_sample_rate, check_signal
from forcestate.simulate import Simulation, simulate

INITIAL_STATES = ("rest", "measured")


def simulator_for(parameters):
    """The integrator of a parameter mapping: :func:`forcestate.simulate.simulate`, or
    :func:`forcestate.memory.boucwen_sim.simulate_hysteretic` when it holds the
    ``boucwen`` term (same call, same result class)."""
    if "boucwen" in parameters:
        from forcestate.memory.boucwen_sim import simulate_hysteretic

        return simulate_hysteretic
    return simulate


def initial_state_from_displacement(
    parameters: dict,
    mass: float,
    force,
    displacement,
    sample_rate: float,
    *,
    n_samples: int = 50,
    **options,
) -> tuple:
    """Initial state (x(0), x'(0)) that best reproduces the first measured samples.

    Least squares on the free-run displacement error over the first ``n_samples``
    samples, started from x(0) = x_m[0] and a central-difference velocity.

    Parameters
    ----------
    parameters : dict of str to float
        The model's coefficients and shape parameters.
    mass : float
        M [kg].
    force : array_like, shape (n,)
        Applied force F [N] (at least ``n_samples`` samples).
    displacement : array_like, shape (m,)
        Measured displacement x_m [m], m >= ``n_samples``; only the first
        ``n_samples`` are used.
    sample_rate : float
        Sample rate fs [Hz].
    n_samples : int
        Samples of the measured displacement used (>= 4).
    **options
        Passed to :func:`simulate` (``interpolation``, ``upsample``, ...).

    Returns
    -------
    (float, float)
        x(0) [m] and x'(0) [m/s].
    """
    sample_rate = check_sample_rate(sample_rate)
    n_samples = int(n_samples)
    measured = check_signal(displacement, name="displacement")
    force = check_signal(force, name="force")
    if n_samples < 4 or measured.size < n_samples or force.size < n_samples:
        raise InputError(
            f"the initial state needs {max(n_samples, 4)} samples of force and displacement"
        )
    head, drive = measured[:n_samples], force[:n_samples]
    v_start = (head[1] - head[0]) * sample_rate
    if n_samples >= 3:
        v_start = (-3.0 * head[0] + 4.0 * head[1] - head[2]) * sample_rate / 2.0
    scale_x = float(np.max(np.abs(head))) or 1.0
    scale_v = float(np.max(np.abs(np.diff(head)))) * sample_rate or 1.0
    options = {**options, "divergence_bound": 1e3 * scale_x}

    integrator = simulator_for(parameters)

    def residual(state):
        sim = integrator(
            parameters,
            mass,
            drive,
            sample_rate,
            initial_displacement=state[0] * scale_x,
            initial_velocity=state[1] * scale_v,
            **options,
        )
        return np.nan_to_num((sim.displacement - head) / scale_x, nan=1e3)

    start = np.array([head[0] / scale_x, v_start / scale_v])
    solution = least_squares(residual, start, method="lm", xtol=1e-12, ftol=1e-12)
    return float(solution.x[0] * scale_x), float(solution.x[1] * scale_v)


def simulate_model(
    model,
    force,
    sample_rate: float,
    *,
    initial: str = "rest",
    measured_displacement=None,
    initial_samples: int = 50,
    initial_displacement: float = 0.0,
    initial_velocity: float = 0.0,
    interpolation: str = "bandlimited",
    **options,
) -> Simulation:
    """Free-run simulation of an :class:`~forcestate.model.IdentifiedModel` under a force.

    Parameters
    ----------
    model : IdentifiedModel
        Mass and parameters (e.g. from ``identify`` or its JSON).
    force : array_like, shape (n_samples,)
        Applied force F [N].
    sample_rate : float
        Sample rate fs [Hz].
    initial : str
        ``"rest"`` (x(0), x'(0) as given, default zero) or ``"measured"`` (fitted to the
        first ``initial_samples`` of ``measured_displacement``).
    measured_displacement : array_like, shape (>= initial_samples,), optional
        Measured displacement x_m [m]; needed for ``initial="measured"``.
    initial_samples : int
        Samples of ``measured_displacement`` used for the initial state.
    initial_displacement, initial_velocity : float
        x(0) [m] and x'(0) [m/s] for ``initial="rest"``.
    interpolation : str
        Force interpolation between samples (see :func:`simulate`); band-limited by
        default, as suits measured records.
    **options
        Passed to :func:`simulate`.

    Returns
    -------
    Simulation
    """
    if initial not in INITIAL_STATES:
        raise InputError(f"initial must be one of {', '.join(INITIAL_STATES)}, got '{initial}'")
    parameters, mass = model.values(), model.mass.value
    options = {**options, "interpolation": interpolation}
    if initial == "measured":
        if measured_displacement is None:
            raise InputError("initial='measured' needs a measured displacement")
        initial_displacement, initial_velocity = initial_state_from_displacement(
            parameters,
            mass,
            force,
            measured_displacement,
            sample_rate,
            n_samples=initial_samples,
            **options,
        )
    return simulator_for(parameters)(
        parameters,
        mass,
        force,
        sample_rate,
        initial_displacement=initial_displacement,
        initial_velocity=initial_velocity,
        **options,
    )


def read_force_file(path, *, sample_rate: float | None = None) -> tuple:
    """Force [N], sample rate [Hz] and any displacement [m] of a force file.

    The same readers and checks as ``identify``: see
    :func:`forcestate.io.forcefile.read_force_file`.
    """
    from forcestate.io.forcefile import read_force_file as read

    return read(path, sample_rate=sample_rate)
