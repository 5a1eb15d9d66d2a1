"""The paper's state estimation filter (Eqs. 7-11 and Appendix Eqs. A7-A9).

The measurement dynamics are a double integrator driven by the measured
acceleration a_m; the augmented state eta is the accelerometer bias
(a = a_m + eta):

    d/dt [x, x', eta] = [[0,1,0],[0,0,1],[0,0,0]] [x, x', eta] + [0,1,0] a_m
    y = x_m = [1, 0, 0] [x, x', eta]          (plus x'_m = [0,1,0] when measured)

and the estimator x_hat' = A x_hat + B a_m + K (y - C x_hat).  With
K = [k1, k2, k3] the error dynamics have the characteristic polynomial
s^3 + k1 s^2 + k2 s + k3, and a constant bias leaves no steady-state error (A9).

Default gains (the paper's rule): the error decays with a frequency three times
the highest test frequency and to 5 % of its initial value in 20 time steps,
i.e. poles at -sigma +- j omega_e and -sigma with omega_e = 3 * 2 pi f_max and
sigma = ln(20) / (20 h).  Without the bias state the poles are -sigma +- j omega_e.

With a measured velocity (outputs displacement and velocity) each measurement corrects
its own state: the velocity and the bias are corrected by the velocity alone, with the
paper's two-state filter one integration up (v' = a_m + eta, eta' = 0, y = x'_m; error
poles -sigma +- j omega_e: gains 2 sigma and sigma^2 + omega_e^2), and the displacement
by the displacement alone, with the decay rate of the rule (pole -sigma):

    K = [[sigma, 0], [0, 2 sigma], [0, sigma^2 + omega_e^2]]   (rows x, x', eta;
                                                               columns x_m, x'_m)

so the error poles are those of the displacement-only design.  Without the bias state
K = [[sigma, 0], [0, sigma]] (both poles -sigma).  A general pole placement with two
outputs is not unique, and the one it used to pick (scipy's place_poles) fed the
velocity innovation into the displacement with a gain of about -66 (at 1 kHz, 10 Hz):
the first-order hold's error at every friction stick (where the acceleration jumps
between samples) then moved the displacement estimate by up to 40 % of its amplitude
(11 % RMS error where the displacement-only design has 0.17 %).

The continuous observer is discretised exactly for inputs that are linear between
samples (first-order hold) and applied as an IIR filter (scipy.signal.lfilter).
A first-order hold integrates a sampled sinusoid with a relative gain error of
(omega h)^2 / 12 (3e-4 at 100 samples per cycle), which would bias the stiffness
by as much.  Each input is therefore pre-corrected to fourth order,
u_k - (u_{k+1} - 2 u_k + u_{k-1}) / 12 (the Euler-Maclaurin correction of the
trapezoidal rule), which cuts the displacement error on the paper's simulation
study from 3.7e-4 to 3e-6 of its RMS.  The correction uses one sample ahead, so
the filter is causal up to one sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forcestate.errors import InputError
from forcestate.recording import check_sample_rate
from forcestate.signals import fourth_order_hold


@dataclass(frozen=True)
class ObserverGains:
    """Gains of the estimation filter and their discretisation.

    Attributes
    ----------
    gains : ndarray, shape (n_states, n_outputs)
        Continuous feedback gains K (k1, k2[, k3] for a displacement-only correction).
    poles : ndarray, shape (n_states,)
        Continuous poles of the error dynamics [1/s].
    augmented : bool
        Whether the accelerometer-bias state is included.
    sample_rate : float
        Sample rate fs [Hz] of the discretisation.
    outputs : tuple of str
        Measured outputs used for correction (``displacement``[, ``velocity``]).
    ad, bd, cd, dd : ndarray
        Discrete state-space matrices mapping inputs [a_m, outputs...] to the states.
    """

    gains: np.ndarray
    poles: np.ndarray
    augmented: bool
    sample_rate: float
    outputs: tuple[str, ...]
    ad: np.ndarray
    bd: np.ndarray
    cd: np.ndarray
    dd: np.ndarray

    @property
    def settle_samples(self) -> int:
        """Samples for an initial error to decay to 1e-4 of its value."""
        sigma = float(np.min(-np.real(self.poles)))
        return int(np.ceil(np.log(1e4) / sigma * self.sample_rate))

    def to_dict(self) -> dict:
        return {
            "gains": self.gains.tolist(),
            "poles": [[float(p.real), float(p.imag)] for p in self.poles],
            "augmented": self.augmented,
            "outputs": list(self.outputs),
        }


def _matrices(augmented: bool, outputs: tuple):
    n = 3 if augmented else 2
    a = np.zeros((n, n))
    a[0, 1] = 1.0
    if augmented:
        a[1, 2] = 1.0
    b = np.zeros((n, 1))
    b[1, 0] = 1.0
    rows = {"displacement": 0, "velocity": 1}
    c = np.zeros((len(outputs), n))
    for i, name in enumerate(outputs):
        c[i, rows[name]] = 1.0
    return a, b, c


def observer_gains(
    highest_frequency: float,
    sample_rate: float,
    *,
    augmented: bool = True,
    outputs: tuple = ("displacement",),
    frequency_factor: float = 3.0,
    decay_fraction: float = 0.05,
    decay_steps: float = 20.0,
    gains=None,
) -> ObserverGains:
    """Design the estimation filter (the paper's rule) or take explicit gains.

    Parameters
    ----------
    highest_frequency : float
        Highest frequency of the test f_max [Hz].
    sample_rate : float
        Sample rate fs [Hz].
    augmented : bool
        Include the accelerometer-bias state (Eqs. A7-A9).
    outputs : tuple of str
        Correcting measurements: ``("displacement",)`` or ``("displacement", "velocity")``.
    frequency_factor : float
        Error-dynamics frequency as a multiple of ``highest_frequency`` (paper: 3).
    decay_fraction, decay_steps : float
        The error decays to ``decay_fraction`` in ``decay_steps`` samples (paper: 5 %, 20).
    gains : array_like, optional
        Explicit continuous gains K, overriding the rule: shape (n_states, n_outputs)
        (rows x, x'[, eta], columns displacement[, velocity]) or those values flat, row
        by row (the order of :meth:`ObserverGains.to_dict`'s ``gains``): 3 values (2
        without the bias state) for a displacement, 6 (4) for a displacement and a
        velocity.

    Returns
    -------
    ObserverGains
    """
    from scipy import signal

    sample_rate = check_sample_rate(sample_rate)
    outputs = tuple(outputs)
    if (
        not outputs
        or outputs[0] != "displacement"
        or not set(outputs) <= {"displacement", "velocity"}
    ):
        raise InputError("the observer needs a displacement channel (velocity optional)")
    a, b, c = _matrices(augmented, outputs)
    n = a.shape[0]
    if gains is not None:
        k = _explicit_gains(gains, augmented, outputs)
    else:
        f_max = float(highest_frequency)
        if not f_max > 0:
            raise InputError("the highest test frequency must be positive")
        omega = frequency_factor * 2.0 * np.pi * f_max
        sigma = np.log(1.0 / decay_fraction) / (decay_steps / sample_rate)
        if len(outputs) == 1:
            poles = [complex(-sigma, omega), complex(-sigma, -omega)]
            if augmented:
                poles.append(-sigma)
            k = np.real(np.poly(poles))[1:].reshape(n, 1)
        else:
            k = velocity_channel_gains(sigma, omega, augmented)
    closed = a - k @ c
    poles = _checked_poles(closed, k)
    inputs = np.hstack([b, k])
    with np.errstate(all="ignore"):  # an overflow is refused below, naming the gains
        ad, bd, cd, dd, _ = signal.cont2discrete(
            (closed, inputs, np.eye(n), np.zeros((n, inputs.shape[1]))),
            1.0 / sample_rate,
            method="foh",
        )
    _check_discretised(k, sample_rate, ad, bd, dd)
    return ObserverGains(k, poles, augmented, sample_rate, outputs, ad, bd, cd, dd)


def velocity_channel_gains(sigma: float, omega: float, augmented: bool = True) -> np.ndarray:
    """Default gains K with displacement and velocity measured.

    Each measurement corrects its own state (see the module docstring): the velocity
    loop is the paper's two-state filter with error poles -sigma +- j omega, the
    displacement loop has the pole -sigma; without the bias state both poles are -sigma.

    Parameters
    ----------
    sigma : float
        Decay rate of the error [1/s] (paper: ln(20) / (20 h)).
    omega : float
        Error-dynamics frequency [rad/s] (paper: 3 * 2 pi f_max).
    augmented : bool
        Include the accelerometer-bias state.

    Returns
    -------
    ndarray, shape (3, 2) or (2, 2)
        Rows x, x'[, eta]; columns displacement, velocity ([1/s], [1]; [1/s^2], [1/s];
        [1/s^3], [1/s^2]).
    """
    if not augmented:
        return np.array([[sigma, 0.0], [0.0, sigma]])
    return np.array([[sigma, 0.0], [0.0, 2.0 * sigma], [0.0, sigma**2 + omega**2]])


def _explicit_gains(gains, augmented: bool, outputs: tuple) -> np.ndarray:
    """Explicit gains as an (n_states, n_outputs) array; an InputError in one line,
    naming the count the channels need, when they do not fit."""
    n, m = (3 if augmented else 2), len(outputs)
    k = np.asarray(gains, dtype=float)
    fits = k.size == n * m and (k.ndim <= 1 or k.shape == (n, m))
    if not fits:
        raise InputError(_count_message(k, outputs))
    k = k.reshape(n, m)
    if not np.all(np.isfinite(k)):
        raise InputError(f"observer gains {_named(k)} must be finite")
    return k


def _count_message(given: np.ndarray, outputs: tuple) -> str:
    """What explicit gains a record with these measured outputs takes, in one line."""
    what = f"{given.size} values" if given.ndim <= 1 else f"shape {given.shape}"
    if len(outputs) == 1:
        return (
            "observer gains for a displacement channel are 3 values k1,k2,k3 (with the bias "
            f"state) or 2 values k1,k2 (without it, augmented=False); {what} given"
        )
    return (
        "observer gains for displacement+velocity channels are 6 values (3 states x 2 "
        "channels, row by row: x from displacement, x from velocity, x' from displacement, "
        "x' from velocity, bias from displacement, bias from velocity) or 4 values (2 "
        f"states x 2 channels, without the bias state, augmented=False); {what} given"
    )


# a discretised pole of a stable design may round to just above 1 for very stiff gains
# (1e20: 1 + 1.1e-12); past this it grows by more than 0.1 % in 1e6 samples
DISCRETE_RADIUS_TOLERANCE = 1e-9


def _named(gains: np.ndarray) -> str:
    """The gains as the user gives them, e.g. ``[1e+50, 1e+50]``."""
    return "[" + ", ".join(f"{value:.6g}" for value in np.ravel(gains)) + "]"


def _checked_poles(closed: np.ndarray, gains: np.ndarray) -> np.ndarray:
    """Continuous poles of the error dynamics A - K C; an InputError naming the gains
    when they are not finite (gains near the largest double overflow) or not stable."""
    unstable = InputError(f"observer gains {_named(gains)} give unstable error dynamics")
    if not np.all(np.isfinite(closed)):
        raise unstable
    try:
        with np.errstate(all="ignore"):
            poles = np.linalg.eigvals(closed)
    except np.linalg.LinAlgError:  # overflow inside the eigenvalue iteration
        raise unstable from None
    if not np.all(np.isfinite(poles)) or np.any(np.real(poles) >= 0):
        raise unstable
    return poles


def _check_discretised(gains, sample_rate, ad, bd, dd) -> None:
    """Refuse, naming the gains, a discretisation that overflowed (gains of about 1e45 and
    more at 1 kHz: the matrix exponential of A - K C over a sample) or whose error
    dynamics are unstable once sampled."""
    problem = None
    if not all(np.all(np.isfinite(m)) for m in (ad, bd, dd)):
        problem = "overflow when discretised"
    elif np.max(np.abs(np.linalg.eigvals(ad))) > 1.0 + DISCRETE_RADIUS_TOLERANCE:
        problem = "give unstable error dynamics when discretised"
    if problem is not None:
        raise InputError(
            f"observer gains {_named(gains)} {problem} at {sample_rate:g} Hz; give smaller gains"
        )


def run_lti(ad, bd, cd, dd, inputs: np.ndarray, initial_state: np.ndarray) -> np.ndarray:
    """Response of a discrete state-space system, applied as IIR filters.

    Parameters
    ----------
    ad, bd, cd, dd : ndarray
        Discrete state-space matrices (n x n, n x m, p x n, p x m).
    inputs : ndarray, shape (n_samples, m)
        Input samples.
    initial_state : ndarray, shape (n,)
        State at the first sample.

    Returns
    -------
    ndarray, shape (n_samples, p)
    """
    from scipy import signal

    n_samples = inputs.shape[0]
    out = np.zeros((n_samples, cd.shape[0]))
    for j in range(bd.shape[1]):
        num, den = signal.ss2tf(ad, bd[:, [j]], cd, dd[:, [j]])
        for i in range(cd.shape[0]):
            out[:, i] += signal.lfilter(num[i], den, inputs[:, j])
    # free response of the initial state, until it has decayed below rounding
    state = np.asarray(initial_state, dtype=float).copy()
    scale = np.max(np.abs(state)) or 1.0
    for k in range(n_samples):
        out[k] += cd @ state
        state = ad @ state
        if np.max(np.abs(state)) < 1e-17 * scale:
            break
    return out


def run_observer(
    gains: ObserverGains,
    acceleration: np.ndarray,
    displacement: np.ndarray,
    velocity: np.ndarray | None = None,
) -> dict:
    """Apply the designed estimation filter to measured signals.

    Parameters
    ----------
    gains : ObserverGains
        From :func:`observer_gains`.
    acceleration : ndarray, shape (n_samples,)
        Measured acceleration a_m [m/s^2].
    displacement : ndarray, shape (n_samples,)
        Measured displacement x_m [m].
    velocity : ndarray, shape (n_samples,), optional
        Measured velocity [m/s]; required when the gains use it.

    Returns
    -------
    dict
        ``displacement`` [m], ``velocity`` [m/s], ``acceleration`` [m/s^2] (a_m + bias),
        ``bias`` [m/s^2] (None without the augmented state), each shape (n_samples,).
    """
    columns = [acceleration, displacement]
    if "velocity" in gains.outputs:
        if velocity is None:
            raise InputError("these observer gains need a velocity channel")
        columns.append(velocity)
    inputs = np.column_stack([fourth_order_hold(column) for column in columns])
    n = gains.ad.shape[0]
    x0 = np.zeros(n)
    x0[0] = displacement[0]
    x0[1] = (
        velocity[0]
        if velocity is not None
        else (displacement[1] - displacement[0]) * gains.sample_rate
    )
    # the first-order-hold discretisation's internal state is x - Gamma2 u, and with
    # C = I the feedthrough D equals Gamma2
    states = run_lti(gains.ad, gains.bd, gains.cd, gains.dd, inputs, x0 - gains.dd @ inputs[0])
    bias = states[:, 2] if gains.augmented else None
    return {
        "displacement": states[:, 0],
        "velocity": states[:, 1],
        "acceleration": acceleration + (bias if bias is not None else 0.0),
        "bias": bias,
    }
