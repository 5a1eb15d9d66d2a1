"""Ground-truth simulation of M x'' + F_T(x, x', q) = F(t) and the sensor model.

Integrator
----------
Fixed-step classical Runge-Kutta (RK4) with sub-steps between samples, compiled
with numba.  The sampled force is interpolated between samples by a 4-point cubic
Lagrange polynomial (local error O(h^4) in the force).  The sub-steps adapt:
the product of the sub-step and the local natural frequency stays below 0.05 rad,
its product with the local rate of the velocity-dependent forces below 0.5, and
``min_substeps`` sets a floor per sample.  With friction, each sub-step is also
kept short enough that the velocity changes by at most a quarter of
(|x'| + v_reg), so velocity reversals and sticking are resolved.  Against an analytic
linear forced response the relative error is below 1e-6, against a tight-tolerance
``scipy.integrate.solve_ivp`` run of a nonlinear joint below 1e-5 (see
``tests/test_simulate.py``).

Measured forces
---------------
A measured record sampled at a few samples per period (the Silverbox: 9 per resonance
period) is not well described by a cubic between samples.  ``interpolation="bandlimited"``
first interpolates the force onto a grid ``upsample`` times finer with a Kaiser-windowed
sinc (exact at the samples, accurate to about 1e-6 up to 0.45 fs; the record is extended by
odd reflection, so the first and last ~50 samples carry an end effect for content near
the Nyquist frequency), then integrates on that grid as above.  With
``min_substeps == max_substeps`` the sub-step is fixed and the response is a smooth
function of the parameters, which :mod:`forcestate.refine` needs.  ``divergence_bound``
stops a diverging simulation early (the rest is NaN) instead of raising.

Friction sticking
-----------------
Friction terms use a regularised sign, sign(x') ~ tanh(x' / v_reg), with the
velocity scale ``friction_velocity`` = v_reg [m/s] (default 1e-5 m/s).  While
the applied force is below the friction level the joint creeps at a velocity of
order v_reg instead of sticking exactly; the integrator resolves the steep
regularised law with its adaptive sub-steps.  Identification treats |x'| below a
stated threshold (much larger than v_reg) as unreliable for sign terms.

Memory
------
The linear memory state q obeys q' + p q = x' and starts at rest.

Sensor model
------------
:func:`measure` turns a simulation into a :class:`~forcestate.recording.Recording`
with per-channel white noise and bias (as fractions of the channel's RMS),
quantisation (a step of ``resolution`` times the channel's full scale, e.g.
1/40000) and an optional time delay per channel.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np

from forcestate.errors import InputError
from forcestate.recording import Recording, Role, check_sample_rate, check_signal
from forcestate.signals import cubic_lagrange
from forcestate.term_kernels import basis_value, kernel_code, sign_code
from forcestate.terms import TERMS, Form, StateData, evaluate, get_term, split_parameters

# the compiled force kernel's parameter vector (pack_parameters): a header, then for every
# active term (in registry order) its code (forcestate.term_kernels), coefficient and
# whether it is a friction (sign) form
_N_TERMS, _VREG, _X_DB, _V_S, _P, _HAS_SIGN, _MEMORY_GAIN = 0, 1, 2, 3, 4, 5, 6
_FIRST, _STRIDE = 7, 3


def pack_parameters(parameters: dict, friction_velocity: float) -> np.ndarray:
    """Parameter vector of the compiled kernel from a name -> value mapping.

    Raises
    ------
    InputError
        For an unknown name, a missing shape value, or a term that is not pointwise
        (``boucwen``: :func:`forcestate.memory.boucwen_sim.simulate_hysteretic`).
    """
    coefficients, shape = split_parameters(parameters)
    active = [(name, value) for name, value in coefficients.items() if value != 0.0]
    order = {name: k for k, name in enumerate(TERMS)}
    active.sort(key=lambda item: order[item[0]])
    vector = np.zeros(_FIRST + _STRIDE * len(active))
    vector[_N_TERMS] = len(active)
    vector[_VREG] = friction_velocity
    vector[_X_DB], vector[_V_S], vector[_P] = (shape.get(k, 0.0) for k in ("x_db", "v_s", "p"))
    for j, (name, value) in enumerate(active):
        code = kernel_code(name)
        at = _FIRST + _STRIDE * j
        vector[at : at + _STRIDE] = code, value, float(sign_code(code))
        vector[_HAS_SIGN] = max(vector[_HAS_SIGN], float(sign_code(code)))
        if get_term(name).form == Form.MEMORY_STATE:
            vector[_MEMORY_GAIN] += abs(value)
    return vector


@numba.njit(cache=True)
def _force_kernel(x, v, q, prm):
    """F_T(x, x', q) [N] of the packed model (sign(x') regularised by tanh(x'/v_reg))."""
    sg = 0.0
    if prm[_HAS_SIGN] != 0.0:
        vreg = prm[_VREG]
        sg = np.tanh(v / vreg) if vreg > 0.0 else np.sign(v)
    f = 0.0
    x_db, v_s = prm[_X_DB], prm[_V_S]
    for j in range(int(prm[_N_TERMS])):
        at = _FIRST + _STRIDE * j
        f += prm[at + 1] * basis_value(int(prm[at]), x, v, q, x_db, v_s, sg)
    return f


@numba.njit(cache=True)
def _rhs(x, v, q, f_applied, mass, prm):
    return v, (f_applied - _force_kernel(x, v, q, prm)) / mass, v - prm[_P] * q


@numba.njit(cache=True)
def _friction_level(x, prm):
    """Sum of |c_j| max over the sign of |basis_j(x, 0)| over the friction terms [N]."""
    level = 0.0
    x_db, v_s = prm[_X_DB], prm[_V_S]
    for j in range(int(prm[_N_TERMS])):
        at = _FIRST + _STRIDE * j
        if prm[at + 2] != 0.0:
            code = int(prm[at])
            up = abs(basis_value(code, x, 0.0, 0.0, x_db, v_s, 1.0))
            down = abs(basis_value(code, x, 0.0, 0.0, x_db, v_s, -1.0))
            level += abs(prm[at + 1]) * max(up, down)
    return level


@numba.njit(cache=True)
def _rk4_step(x, v, q, t, h, i, dt, force, mass, prm):
    fa = cubic_lagrange(force, i, t / dt)
    fb = cubic_lagrange(force, i, (t + 0.5 * h) / dt)
    fc = cubic_lagrange(force, i, (t + h) / dt)
    k1x, k1v, k1q = _rhs(x, v, q, fa, mass, prm)
    k2x, k2v, k2q = _rhs(x + 0.5 * h * k1x, v + 0.5 * h * k1v, q + 0.5 * h * k1q, fb, mass, prm)
    k3x, k3v, k3q = _rhs(x + 0.5 * h * k2x, v + 0.5 * h * k2v, q + 0.5 * h * k2q, fb, mass, prm)
    k4x, k4v, k4q = _rhs(x + h * k3x, v + h * k3v, q + h * k3q, fc, mass, prm)
    return (
        x + h * (k1x + 2 * k2x + 2 * k3x + k4x) / 6.0,
        v + h * (k1v + 2 * k2v + 2 * k3v + k4v) / 6.0,
        q + h * (k1q + 2 * k2q + 2 * k3q + k4q) / 6.0,
        k1v,
    )


@numba.njit(cache=True)
def _integrate(force, mass, prm, dt, x0, v0, min_sub, max_sub, bound):
    n = force.size
    xs = np.empty(n)
    vs = np.empty(n)
    qs = np.empty(n)
    subs = np.empty(n, dtype=np.int64)
    x, v, q = x0, v0, 0.0
    xs[0], vs[0], qs[0] = x, v, q
    subs[0] = 0
    vreg = prm[_VREG]
    h_min = dt / max_sub
    fixed = min_sub == max_sub
    for i in range(n - 1):
        h_smooth = dt / min_sub
        if not fixed:
            # local natural frequency and damping rate of the smooth part of the model
            dx = 1e-7 * (abs(x) + 1e-6)
            dv = max(1e-7 * abs(v), 1e-9)
            kx = (_force_kernel(x + dx, v, q, prm) - _force_kernel(x - dx, v, q, prm)) / (2 * dx)
            kv = (_force_kernel(x, v + dv, q, prm) - _force_kernel(x, v - dv, q, prm)) / (2 * dv)
            omega = np.sqrt(abs(kx) / mass + prm[_MEMORY_GAIN] / mass)
            rate = max(abs(kv) / mass, prm[_P])
            if omega > 0.0:
                h_smooth = min(h_smooth, 0.05 / omega)
            if rate > 0.0:
                h_smooth = min(h_smooth, 0.5 / rate)
        t = 0.0
        steps = 0
        while t < dt * (1.0 - 1e-12):
            h = min(h_smooth, dt - t)
            if vreg > 0.0 and not fixed:
                level = _friction_level(x, prm)
                if level > 0.0:
                    # resolve the regularised sign: its rate, and no step may carry the
                    # velocity across zero by more than its own size plus v_reg
                    sech2 = 1.0 - np.tanh(v / vreg) ** 2
                    friction_rate = level / (mass * vreg) * sech2
                    if friction_rate > 0.0:
                        h = min(h, 0.5 / friction_rate)
                    accel = abs(_rhs(x, v, q, cubic_lagrange(force, i, t / dt), mass, prm)[1])
                    if accel > 0.0:
                        h = min(h, 0.25 * (abs(v) + vreg) / accel)
            h = max(h, min(h_min, dt - t))
            x, v, q, _ = _rk4_step(x, v, q, t, h, i, dt, force, mass, prm)
            t += h
            steps += 1
        subs[i + 1] = steps
        xs[i + 1], vs[i + 1], qs[i + 1] = x, v, q
        if not abs(x) <= bound:
            # diverged (or NaN): stop and mark the rest as undefined
            xs[i + 1 :] = np.nan
            vs[i + 1 :] = np.nan
            qs[i + 1 :] = np.nan
            subs[i + 1 :] = 0
            break
    return xs, vs, qs, subs


@numba.njit(cache=True)
def _transmitted_series(xs, vs, qs, prm):
    out = np.empty(xs.size)
    for i in range(xs.size):
        out[i] = _force_kernel(xs[i], vs[i], qs[i], prm)
    return out


@dataclass(frozen=True)
class Simulation:
    """The true response of a simulated joint.

    Attributes
    ----------
    sample_rate : float
        Sample rate fs [Hz].
    force : ndarray, shape (n_samples,)
        Applied force F [N].
    displacement, velocity, acceleration : ndarray, shape (n_samples,)
        True states [m], [m/s], [m/s^2]; acceleration = (F - F_T) / M exactly.
    transmitted_force : ndarray, shape (n_samples,)
        F_T(x, x', q) [N].
    memory_state : ndarray, shape (n_samples,)
        Linear memory state q [m] (zeros without a memory term).
    mass : float
        M [kg].
    parameters : dict
        The model's coefficients and shape parameters by name.
    friction_velocity : float
        Regularisation velocity of the sign function [m/s].
    substeps : ndarray, shape (n_samples,)
        RK4 sub-steps used to reach each sample.
    """

    sample_rate: float
    force: np.ndarray
    displacement: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    transmitted_force: np.ndarray
    memory_state: np.ndarray
    mass: float
    parameters: dict[str, float] = field(default_factory=dict)
    friction_velocity: float = 1e-5
    substeps: np.ndarray | None = None

    @property
    def time(self) -> np.ndarray:
        return np.arange(self.force.size) / self.sample_rate

    def to_recording(self, roles=("force", "acceleration", "displacement")) -> Recording:
        """The true signals as a noise-free :class:`Recording` with the given channels."""
        data = {role: getattr(self, role) for role in roles}
        return Recording.from_arrays(sample_rate=self.sample_rate, source="<simulation>", **data)


INTERPOLATIONS = ("cubic", "bandlimited")
BANDLIMITED_HALF_WIDTH = 48  # samples either side in the windowed-sinc interpolator
BANDLIMITED_KAISER_BETA = 12.0


def bandlimited_upsample(values, factor: int, *, half_width: int = BANDLIMITED_HALF_WIDTH):
    """Band-limited interpolation of a sampled signal onto a grid ``factor`` times finer.

    A Kaiser-windowed sinc (beta 12, ``half_width`` samples either side) applied by
    polyphase filtering; the record is extended by odd reflection at both ends.  The
    interpolator is exact at the original samples and accurate to about 1e-6 up to
    0.45 times the sample rate.

    Parameters
    ----------
    values : ndarray, shape (n_samples,)
        Samples on the coarse grid.
    factor : int
        Fine samples per coarse sample (>= 1).
    half_width : int
        Half-length of the interpolating kernel [coarse samples].

    Returns
    -------
    ndarray, shape ((n_samples - 1) * factor + 1,)
        The interpolated signal; element ``k * factor`` equals ``values[k]``.
    """
    from scipy import signal

    values = np.asarray(values, dtype=float)
    factor = int(factor)
    if factor < 1:
        raise InputError(f"upsampling factor must be at least 1, got {factor}")
    if factor == 1:
        return values.copy()
    offsets = np.arange(-half_width * factor, half_width * factor + 1)
    taps = np.sinc(offsets / factor) * np.kaiser(offsets.size, BANDLIMITED_KAISER_BETA)
    # odd reflection about the end samples keeps the value and slope continuous there
    pad = min(half_width + 1, values.size - 1)
    head = 2.0 * values[0] - values[pad:0:-1]
    tail = 2.0 * values[-1] - values[-2 : -pad - 2 : -1]
    extended = np.concatenate([head, values, tail])
    # resample_poly scales the taps by ``factor`` itself
    fine = signal.resample_poly(extended, factor, 1, window=taps / factor, padtype="constant")
    fine = fine[pad * factor : (pad + values.size - 1) * factor + 1]
    fine[::factor] = values  # exact at the samples (the sinc's zeros make it so to rounding)
    return fine


def _checked_inputs(
    sample_rate, force, mass, friction_velocity, interpolation, min_substeps, max_substeps
) -> tuple[float, np.ndarray, float]:
    """(fs [Hz], force [N], M [kg]) checked, or InputError naming the bad option."""
    sample_rate = check_sample_rate(sample_rate)
    force = check_signal(force, name="force")
    if force.size < 4:
        raise InputError("the force needs at least 4 samples")
    mass = float(mass)
    if not np.isfinite(mass) or mass <= 0:
        raise InputError(f"mass must be finite and positive, got {mass}")
    if not friction_velocity > 0:
        raise InputError("friction_velocity must be positive")
    if interpolation not in INTERPOLATIONS:
        raise InputError(
            f"interpolation must be one of {', '.join(INTERPOLATIONS)}, got '{interpolation}'"
        )
    if int(min_substeps) < 1 or int(max_substeps) < int(min_substeps):
        raise InputError("need 1 <= min_substeps <= max_substeps")
    return sample_rate, force, mass


def simulate(
    parameters: dict,
    mass: float,
    force,
    sample_rate: float,
    *,
    initial_displacement: float = 0.0,
    initial_velocity: float = 0.0,
    friction_velocity: float = 1e-5,
    min_substeps: int = 8,
    max_substeps: int = 200_000,
    interpolation: str = "cubic",
    upsample: int = 8,
    divergence_bound: float | None = None,
    drive: np.ndarray | None = None,
) -> Simulation:
    """Integrate M x'' + F_T(x, x', q) = F(t) from the given initial state.

    Parameters
    ----------
    parameters : dict of str to float
        Term coefficients and shape parameters by name (see :mod:`forcestate.terms`).
    mass : float
        M [kg].
    force : array_like, shape (n_samples,)
        Applied force F [N], sampled at ``sample_rate``.
    sample_rate : float
        Sample rate fs [Hz].
    initial_displacement, initial_velocity : float
        x(0) [m] and x'(0) [m/s].
    friction_velocity : float
        Regularisation velocity v_reg [m/s] of sign(x') ~ tanh(x'/v_reg).
    min_substeps, max_substeps : int
        Bounds of the RK4 sub-steps per sample.  Equal values fix the sub-step (the
        response is then a smooth function of the parameters, as an optimiser needs).
    interpolation : str
        How the force is known between samples: ``"cubic"`` (4-point Lagrange, for
        signals with many samples per period) or ``"bandlimited"`` (windowed sinc onto a
        grid ``upsample`` times finer, then cubic; for measured records sampled at a
        few samples per period).
    upsample : int
        Fine samples per sample for ``"bandlimited"``.
    divergence_bound : float, optional
        Stop integrating once |x| exceeds this [m]; the rest of the response is NaN.
        Without it, a diverging simulation raises InputError.
    drive : ndarray, shape ((n_samples - 1) * upsample + 1,), optional
        ``bandlimited_upsample(force, upsample)`` computed once by the caller, for
        repeated simulations under the same force (``"bandlimited"`` only).

    Returns
    -------
    Simulation
    """
    sample_rate, force, mass = _checked_inputs(
        sample_rate, force, mass, friction_velocity, interpolation, min_substeps, max_substeps
    )
    prm = pack_parameters(parameters, friction_velocity)
    factor = int(upsample) if interpolation == "bandlimited" else 1
    if drive is None or factor == 1:
        drive = bandlimited_upsample(force, factor) if factor > 1 else force
    elif np.shape(drive) != ((force.size - 1) * factor + 1,):
        raise InputError(f"drive must have {(force.size - 1) * factor + 1} samples")
    bound = np.inf if divergence_bound is None else float(divergence_bound)
    xs, vs, qs, subs = _integrate(
        drive,
        mass,
        prm,
        1.0 / (sample_rate * factor),
        float(initial_displacement),
        float(initial_velocity),
        max(1, -(-int(min_substeps) // factor)),
        max(1, -(-int(max_substeps) // factor)),
        bound,
    )
    if factor > 1:
        per_sample = np.concatenate(
            [[0], np.add.reduceat(subs[1:], np.arange(0, subs.size - 1, factor))]
        )
        xs, vs, qs, subs = xs[::factor], vs[::factor], qs[::factor], per_sample
    finite = bool(np.all(np.isfinite(xs)) and np.all(np.isfinite(vs)))
    if not finite and divergence_bound is None:
        raise InputError("the simulation diverged (unstable model or too large a force)")
    ft = _transmitted_series(xs, vs, qs, prm)
    return Simulation(
        sample_rate=sample_rate,
        force=force,
        displacement=xs,
        velocity=vs,
        acceleration=(force - ft) / mass,
        transmitted_force=ft,
        memory_state=qs,
        mass=mass,
        parameters=dict(parameters),
        friction_velocity=friction_velocity,
        substeps=subs,
    )


def transmitted_force_of(
    parameters: dict, displacement, velocity, memory_state=None, friction_velocity: float = 0.0
) -> np.ndarray:
    """The compiled kernel's F_T [N] on given states (cross-check of :func:`terms.evaluate`).

    With ``friction_velocity=0`` the sign is exact.
    """
    x = np.asarray(displacement, dtype=float)
    v = np.asarray(velocity, dtype=float)
    q = np.zeros_like(x) if memory_state is None else np.asarray(memory_state, dtype=float)
    return _transmitted_series(x, v, q, pack_parameters(parameters, friction_velocity))


def measure(
    simulation: Simulation,
    *,
    roles=("force", "acceleration", "displacement"),
    noise: dict | None = None,
    bias: dict | None = None,
    resolution: float | None = None,
    delay: dict | None = None,
    rng: np.random.Generator | None = None,
) -> Recording:
    """Sensor model: the measured channels of a simulation.

    Parameters
    ----------
    simulation : Simulation
        The true response.
    roles : tuple of str
        Which channels are measured (``force`` plus any of the motion roles).
    noise : dict of str to float, optional
        White-noise standard deviation per channel as a fraction of its RMS.
    bias : dict of str to float, optional
        Constant offset per channel as a fraction of its RMS (accelerometer bias).
    resolution : float, optional
        Quantisation step as a fraction of each channel's full scale (max |value|),
        e.g. 1/40000.
    delay : dict of str to float, optional
        Time delay per channel [s] (the channel records the signal at t - delay).
    rng : numpy.random.Generator, optional
        Source of noise; required when ``noise`` is given.

    Returns
    -------
    Recording
    """
    from scipy.interpolate import CubicSpline

    noise, bias, delay = dict(noise or {}), dict(bias or {}), dict(delay or {})
    for option in (noise, bias, delay):
        for role in option:
            if role not in roles:
                raise InputError(f"sensor option for '{role}', which is not a measured channel")
    if noise and rng is None:
        raise InputError("noise needs a seeded numpy.random.Generator (rng)")
    time = simulation.time
    measured = {}
    for role in roles:
        Role(role)
        true = np.asarray(getattr(simulation, role), dtype=float)
        rms = float(np.sqrt(np.mean(true**2)))
        values = true.copy()
        if delay.get(role, 0.0):
            values = CubicSpline(time, true)(np.clip(time - delay[role], 0.0, time[-1]))
        if role in noise:
            values = values + noise[role] * rms * rng.standard_normal(values.size)
        values = values + bias.get(role, 0.0) * rms
        if resolution:
            step = resolution * float(np.max(np.abs(true)))
            if step > 0:
                values = step * np.round(values / step)
        measured[role] = values
    return Recording.from_arrays(
        sample_rate=simulation.sample_rate, source="<simulation>", **measured
    )


def reference_evaluate(parameters: dict, simulation: Simulation) -> np.ndarray:
    """F_T of the registry's numpy bases on a simulation's states (exact sign)."""
    state = StateData(
        simulation.displacement,
        simulation.velocity,
        simulation.sample_rate,
        memory_state=simulation.memory_state,
    )
    return evaluate(parameters, state)
