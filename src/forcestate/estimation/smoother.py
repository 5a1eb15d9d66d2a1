"""Steady-state Kalman filter and Rauch-Tung-Striebel smoother for any set of motion sensors.

Model
-----
A kinematic state s = [x, x', x'' (, beta)] driven by white jerk of intensity q [m^2/s^5];
beta is the accelerometer bias, a slow random walk, present when an acceleration is
measured together with a displacement or a velocity.  Any non-empty subset of
displacement x_m = x, velocity v_m = x' and acceleration a_m = x'' + beta is measured, each
with white noise of its own standard deviation.  The model is discretised exactly (Van
Loan).  Its steady-state Kalman gain K comes from one ``solve_discrete_are`` (structure-
preserving doubling where the Schur method fails on widely scaled noise levels), the RTS
gain G = P_f F^T P^-1 and the smoothed covariance P_s from one discrete Lyapunov
equation.  A fixed-interval smoother is zero-phase: no lag between states and force.

Application as IIR filters
--------------------------
With constant gains the filter s_k = (I - K H) F s_{k-1} + K y_k and the smoother
t_k = G t_{k+1} + (I - G F) s_k are linear time-invariant.  Both are put in real modal
(block-diagonal) form of 1x1 and 2x2 blocks (coupled form): each block is a scalar
first-order recursion (complex for a 2x2 block), run by numpy scans
(:mod:`~forcestate.estimation.smoother_scan`, exact to rounding) on segments of 2^16
samples, or past ``NUMBA_SAMPLES`` samples by cached numba kernels that advance every block
in one loop (:mod:`~forcestate.estimation.smoother_numba`).  The forward pass runs over time,
the backward pass over reversed time; a state carried between chunks starts the next one,
so chunked and whole-record application agree to rounding.  The whole-record path writes
the forward states into one array and the backward pass overwrites it in place with the
smoothed states.  :func:`smooth_chunks` streams a
record that does not fit in memory in two passes: forward over the chunks keeping only
the filter state at each chunk boundary, then over the chunks in reverse, recomputing
each chunk's forward states from its boundary state and running the backward pass with
the carried smoother state.

Start and end
-------------
The backward pass starts from the exact RTS terminal condition (the filtered state).  The
forward pass is warm-started by running the same filter over the first samples in reverse
time (the kinematic model is time-reversible with x' -> -x') over the first samples (until
its slowest mode has decayed to 1e-8, at most 2^20 samples, read across the first chunks), so
the start carries only a filter-quality error instead of a start-up transient.

Noise levels and jerk intensity
-------------------------------
An unknown noise standard deviation is read from the channel's spectrum above the band
that carries the excitation (``band_frequency``, by default where 99.9 % of the force
power lies): the median Welch density there times fs / 2 (:func:`spectral_noise_floor`).
The robust fourth-difference floor (MAD of the fourth difference / sqrt(70),
:func:`noise_floor`) is its sanity bound: signal leaking in can only raise either, so the
smaller is used (:func:`noise_level`); the fourth difference alone when the band reaches
the Nyquist frequency, with a warning.  (A record such as the Silverbox, with content up
to 0.65 of Nyquist, makes the fourth difference read signal as noise: 2.4 mV instead of
0.03 mV.)  An unknown jerk intensity minimises the generalised cross-validation score
(or maximises the innovation likelihood) over log q: a coarse grid over smoother
bandwidths from 3e-4 rad/sample to pi rad/sample (the score degenerates past Nyquist),
then nine points a quarter cell apart around the best one and a parabola through the
best three, on the middle 2^15 samples.  Both are reported in :class:`SmootherGains` and
in the States (``noise_levels``, ``jerk_intensity``).

Modules
-------
:mod:`~forcestate.estimation.smoother_design` (model and gains),
:mod:`~forcestate.estimation.smoother_apply` (IIR application, chunks) and
:mod:`~forcestate.estimation.smoother_noise` (noise levels, jerk search); this module
keeps the public names and the estimator adapter :func:`smoother_states`.

Drift and bias
--------------
The bias random-walk intensity is chosen so that bias and acceleration are separated at
``bias_frequency`` f_b [Hz]: the bias spectrum q_b / w^2 equals the spectrum of the
acceleration error implied by the displacement/velocity noise at w_b = 2 pi f_b.  Below
f_b the acceleration comes from the displacement (or velocity); a constant bias leaves no
steady-state error.  Without a displacement channel the integrated displacement is not
observable; a pseudo-measurement x = 0 of standard deviation sigma_p with
1 / sigma_p^2 = w_c^2 / sigma_v^2 + w_c^4 / sigma_a^2 makes the smoother a zero-phase
high-pass of x, x' and x'' with its -6 dB cut-off at ``drift_frequency`` f_c = w_c / (2 pi)
(fourth order for acceleration only: |H| = w^4 / (w^4 + w_c^4)).  Motion below f_c is lost
and the result carries a warning saying so.
"""

from forcestate.errors import InputError
from forcestate.estimation.result import States
from forcestate.estimation.smoother_apply import BLOCK_SIZE, run_smoother, smooth_chunks
from forcestate.estimation.smoother_design import _UNITS, CHANNELS, SmootherGains, smoother_gains
from forcestate.estimation.smoother_noise import (
    NO_BAND_METHOD,
    design_smoother,
    lowest_test_frequency,
    noise_floor,
    noise_level,
    power_frequency,
    spectral_noise_floor,
)
from forcestate.signals import power_frequencies

BAND_FRACTION = 0.999  # the excitation band: where this fraction of the force power lies

__all__ = [
    "BLOCK_SIZE",
    "CHANNELS",
    "SmootherGains",
    "design_smoother",
    "lowest_test_frequency",
    "noise_floor",
    "noise_level",
    "power_frequency",
    "run_smoother",
    "smooth_chunks",
    "smoother_gains",
    "smoother_states",
    "smoother_warnings",
    "spectral_noise_floor",
]


SMOOTHER_OPTIONS = (
    "noise_std",
    "jerk_intensity",
    "bias_frequency",
    "drift_frequency",
    "band_frequency",
    "jerk_method",
)
_OBSERVER_OPTIONS = ("test_frequency", "gains", "augmented")


def smoother_warnings(gains, band_frequency: float) -> list:
    """The smoother's data warnings, in memory (:func:`smoother_states`) and streamed:
    the drift high-pass, the noise levels estimated from the data, a band too near the
    Nyquist frequency.

    Parameters
    ----------
    gains : SmootherGains
        The designed smoother.
    band_frequency : float
        Upper end of the excitation band the noise floors were read above [Hz].
    """
    warnings = []
    if gains.drift_frequency is not None:
        warnings.append(
            f"no displacement channel: the mean {'/'.join(gains.channels)} was removed "
            f"and the states are high-passed at {gains.drift_frequency:.4g} Hz "
            "(-6 dB, zero phase); motion below that frequency is lost"
        )
    methods = dict(gains.noise_methods)
    if gains.estimated:
        levels = ", ".join(
            f"{name} {value:.3g} {_UNITS[name]} ({methods.get(name, 'given')})"
            for name, value in zip(gains.channels, gains.noise_std, strict=True)
            if name in gains.estimated
        )
        warnings.append(
            f"smoother noise levels estimated from the data: {levels or 'none'}; "
            f"jerk intensity {gains.jerk_intensity:.3g} m^2/s^5"
            + (" (estimated)" if "jerk_intensity" in gains.estimated else "")
        )
    if NO_BAND_METHOD in methods.values():
        warnings.append(
            f"the force carries power up to {band_frequency:.4g} Hz, too near the Nyquist "
            f"frequency {0.5 * gains.sample_rate:.4g} Hz to read a noise floor above it; "
            "the fourth-difference noise levels may be over-estimated (give noise_std)"
        )
    return warnings


def smoother_states(
    recording,
    *,
    noise_std: dict | None = None,
    jerk_intensity: float | None = None,
    bias_frequency: float | None = None,
    drift_frequency: float | None = None,
    band_frequency: float | None = None,
    jerk_method: str = "gcv",
    **unknown,
):
    """Estimator adapter: :class:`~forcestate.estimation.states.States` from a recording.

    Parameters
    ----------
    recording : Recording
        Force plus any non-empty set of motion channels.
    noise_std : dict of str to float, optional
        Known noise standard deviations by channel [m], [m/s], [m/s^2].
    jerk_intensity : float, optional
        White-jerk intensity q [m^2/s^5]; chosen by GCV when not given.
    bias_frequency, drift_frequency : float, optional
        Bias separation and drift cut-off [Hz]; default 1/10 and 1/4 of the frequency below
        which 1 % of the force power lies.
    band_frequency : float, optional
        Upper end of the excitation band [Hz] above which the noise floors are read;
        default: the frequency below which 99.9 % of the force power lies.
    jerk_method : str
        ``"gcv"`` or ``"likelihood"``.

    Raises
    ------
    InputError
        For any other option (the observer's ``test_frequency``, ``gains`` and
        ``augmented`` do not apply to the smoother).
    """
    if unknown:
        name = sorted(unknown)[0]
        hint = " (an observer option)" if name in _OBSERVER_OPTIONS else ""
        raise InputError(
            f"unknown smoother option '{name}'{hint}; the smoother takes "
            + ", ".join(SMOOTHER_OPTIONS)
        )
    channels = {name: recording.get(name) for name in CHANNELS if recording.get(name) is not None}
    low, band = power_frequencies(recording.force, recording.sample_rate, (0.01, BAND_FRACTION))
    bias_frequency = bias_frequency or 0.1 * low
    drift_frequency = drift_frequency or 0.25 * low
    band_frequency = band_frequency or band
    gains = design_smoother(
        recording.sample_rate,
        noise_std=noise_std,
        jerk_intensity=jerk_intensity,
        bias_frequency=bias_frequency,
        drift_frequency=drift_frequency,
        band_frequency=band_frequency,
        jerk_method=jerk_method,
        **channels,
    )
    result = run_smoother(gains, **channels)
    warnings = smoother_warnings(gains, band_frequency)
    methods = dict(gains.noise_methods)
    std = gains.std
    return States(
        displacement=result["displacement"],
        velocity=result["velocity"],
        acceleration=result["acceleration"],
        sample_rate=recording.sample_rate,
        estimator="smoother",
        channels=tuple(role.value for role in recording.motion_roles),
        displacement_std=std["displacement"],
        velocity_std=std["velocity"],
        acceleration_std=std["acceleration"],
        bias=result["bias"],
        settle_samples=min(gains.settle_samples, recording.n_samples // 4),
        warnings=tuple(warnings),
        noise_levels=tuple(zip(gains.channels, gains.noise_std, strict=True)),
        noise_methods=tuple((name, methods.get(name, "given")) for name in gains.channels),
        jerk_intensity=gains.jerk_intensity,
        design=gains,
    )
