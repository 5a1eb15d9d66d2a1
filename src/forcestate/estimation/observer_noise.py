"""What channel noise does to the observer's estimates, and to the damping fitted on them.

The observer (:mod:`forcestate.estimation.observer`) is a linear filter, so white noise
of standard deviation s_j on measured channel j reaches its estimates as coloured noise
whose covariance follows from the designed gains alone.  With the discrete filter
x_{k+1} = A x_k + B u_k, y_k = x_k + D u_k (as applied, the input first pre-corrected by
the fourth-order hold's taps [-1/12, 14/12, -1/12]) the impulse response from a channel is
g_{-1} = c1 D, g_0 = c0 D + c1 B, g_1 = c1 D + c0 B + c1 A B and g_m = A^(m-2) B' for
m >= 2, B' = (c1 A^2 + c0 A + c1 I) B; its covariance is the sum of g g^T over the first
three plus the solution P of the discrete Lyapunov equation P = A P A^T + B' B'^T.

The estimates' errors are strongly correlated: displacement noise filtered by the
observer reaches the displacement, the velocity and the bias (the acceleration) at once
(on the paper's rule at 2 kHz and a 2 Hz test the displacement and velocity errors
correlate at 0.88, the velocity and acceleration errors at 0.98).  A least-squares fit
of F_T = F - M x'' on regressors (x, x') with errors e then converges to
beta + Delta with, to first order in the errors' covariance Sigma,

    Delta = -(S + Sigma)^-1 (Sigma beta + M cov(e, e_a))

(S the covariance of the true regressors).  The velocity's own share, var(e_v) / var(x'),
is small (0.3 % there); the damping bias comes from the cross term k cov(e_x, e_v):
a stiffness-dominated joint turns a small shared error into a large damping error (-17 %
predicted, -12 to -20 % observed on ten seeds with 0.4 % displacement noise, a loss factor
of 6e-4).  :func:`observer_noise_warnings` evaluates Delta for the record's equivalent
linear joint (the measured force regressed on the estimated displacement and velocity);
the inertia term needs the mass, which the estimator does not know, and is left out (it
adds to the bias on the paper's design: M cov(e_v, e_a) > 0).

Every engine gives the same warning: the regression is taken from the
:class:`StateMoments` of (x, x', F) over the samples past the start-up transient, which
the streamed engines (chunks, threads, Dask) merge across their chunks
(:func:`moment_warnings`), and the channels' noise levels are read from the same
bounded middle segment of the record (:func:`segment_noise_levels`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forcestate.estimation.observer import ObserverGains

HOLD_TAPS = (-1.0 / 12.0, 14.0 / 12.0)  # fourth_order_hold: c1 (neighbours), c0 (centre)
DAMPING_BIAS_WARNING = 0.02  # warn when the damping is predicted biased by more than this


def observer_error_covariance(gains: ObserverGains, noise_std: dict) -> np.ndarray:
    """Covariance of the observer's estimation errors from white noise on its channels.

    Parameters
    ----------
    gains : ObserverGains
        The designed filter (:func:`forcestate.estimation.observer.observer_gains`).
    noise_std : dict of str to float
        Noise standard deviation of the measured channels: ``acceleration`` [m/s^2],
        ``displacement`` [m], ``velocity`` [m/s] (those the filter reads; a missing one
        counts as noise-free).

    Returns
    -------
    ndarray, shape (3, 3)
        Covariance of the errors of (displacement [m], velocity [m/s], acceleration
        [m/s^2]); the acceleration estimate is a_m + bias, so its error holds the
        accelerometer's own noise too.
    """
    from scipy.linalg import solve_discrete_lyapunov

    ad, bd, dd = gains.ad, gains.bd, gains.dd
    n = ad.shape[0]
    # rows (x, x', a_hat) of the filter's states: a_hat = bias (+ a_m, added below)
    rows = np.zeros((3, n))
    rows[0, 0] = rows[1, 1] = 1.0
    if gains.augmented:
        rows[2, 2] = 1.0
    c1, c0 = HOLD_TAPS
    identity = np.eye(n)
    covariance = np.zeros((3, 3))
    for column, name in enumerate(("acceleration", *gains.outputs)):
        std = float(noise_std.get(name) or 0.0)
        if std == 0.0:
            continue
        b, d = bd[:, [column]], dd[:, [column]]
        lags = [c1 * d, c0 * d + c1 * b, c1 * d + c0 * b + c1 * ad @ b]
        tail = (c1 * ad @ ad + c0 * ad + c1 * identity) @ b
        outputs = [rows @ lag for lag in lags]
        if name == "acceleration":  # a_hat = a_m + bias: the raw sample itself
            outputs[1] = outputs[1] + np.array([[0.0], [0.0], [1.0]])
        spread = solve_discrete_lyapunov(ad, tail @ tail.T, method="bilinear")
        total = sum(out @ out.T for out in outputs) + rows @ spread @ rows.T
        covariance += std**2 * total
    return 0.5 * (covariance + covariance.T)


def linear_coefficient_bias(
    state_covariance: np.ndarray,
    error_covariance: np.ndarray,
    coefficients: np.ndarray,
    target_error_covariance: np.ndarray | None = None,
) -> np.ndarray:
    """First-order bias of least-squares coefficients on regressors with errors.

    Parameters
    ----------
    state_covariance : ndarray, shape (p, p)
        Covariance of the estimated regressors (true regressors plus their errors).
    error_covariance : ndarray, shape (p, p)
        Covariance Sigma of the regressors' errors.
    coefficients : ndarray, shape (p,)
        The coefficients beta of the true relation.
    target_error_covariance : ndarray, shape (p,), optional
        Covariance of the regressors' errors with the target's error.

    Returns
    -------
    ndarray, shape (p,)
        Delta = S_hat^-1 (cov(e, e_target) - Sigma beta), S_hat = ``state_covariance``.
    """
    right = -error_covariance @ np.asarray(coefficients, dtype=float)
    if target_error_covariance is not None:
        right = right + target_error_covariance
    return np.linalg.solve(state_covariance, right)


@dataclass(frozen=True)
class StateMoments:
    """Count, means and centred sums of products of (x [m], x' [m/s], F [N]) over a set of
    samples, mergeable across chunks (the pairwise update of Chan, Golub and LeVeque), so
    the equivalent linear joint of :func:`moment_warnings` is one definition for the record
    read whole and read in chunks.

    Attributes
    ----------
    count : int
        Samples.
    mean : ndarray, shape (3,)
        Means of x, x', F.
    centred : ndarray, shape (3, 3)
        Sums over the samples of the products of the deviations from the means.
    """

    count: int
    mean: np.ndarray
    centred: np.ndarray

    @classmethod
    def of(cls, displacement, velocity, force) -> StateMoments:
        """The moments of these samples (1-D arrays of one length)."""
        rows = np.vstack([displacement, velocity, force]).astype(float, copy=False)
        if rows.shape[1] == 0:
            return NO_MOMENTS
        mean = rows.mean(axis=1)
        deviations = rows - mean[:, None]
        return cls(rows.shape[1], mean, deviations @ deviations.T)

    def merged(self, other: StateMoments) -> StateMoments:
        """The moments of both sample sets."""
        if other.count == 0:
            return self
        if self.count == 0:
            return other
        count = self.count + other.count
        step = other.mean - self.mean
        mean = self.mean + step * (other.count / count)
        spread = np.outer(step, step) * (self.count * other.count / count)
        return StateMoments(count, mean, self.centred + other.centred + spread)


NO_MOMENTS = StateMoments(0, np.zeros(3), np.zeros((3, 3)))


def middle_segment(n_samples: int, limit: int) -> tuple[int, int]:
    """Samples lo:hi of the middle ``limit`` samples of a record (the whole record when
    shorter): the segment the streamed smoother designs on and every engine reads the
    observer's noise levels from (``limit``: ``EXACT_SPECTRUM_LIMIT`` of
    :mod:`forcestate.estimation.states`)."""
    lo = max(0, (n_samples - limit) // 2)
    return lo, min(n_samples, lo + limit)


def segment_noise_levels(read, channels, n_samples: int, sample_rate: float, limit: int) -> dict:
    """Noise standard deviation (SI) of each channel on :func:`middle_segment`, by
    :func:`forcestate.estimation.smoother_noise.noise_level`.

    Parameters
    ----------
    read : callable
        ``read(name, lo, hi)``: samples lo:hi of channel ``name`` (SI).
    channels : sequence of str
        The filter's channels (acceleration, displacement[, velocity]).
    n_samples : int
        Length of the record.
    sample_rate : float
        fs [Hz].
    limit : int
        Samples of the segment at most (``EXACT_SPECTRUM_LIMIT``).

    Returns
    -------
    dict of str to float
        NaN for a channel whose segment is not finite (no warning is then given).
    """
    from forcestate.estimation.smoother_noise import noise_level

    lo, hi = middle_segment(n_samples, limit)
    levels = {}
    for name in channels:
        values = np.asarray(read(name, lo, hi), dtype=float)
        finite = bool(np.isfinite(values).all())
        levels[name] = noise_level(values, sample_rate)[0] if finite else float("nan")
    return levels


def observer_noise_warnings(
    gains: ObserverGains,
    noise_std: dict,
    displacement: np.ndarray,
    velocity: np.ndarray,
    force: np.ndarray,
    used: np.ndarray | None = None,
) -> list[str]:
    """The warning of a damping biased by the observer's shared noise, when above 2 %.

    Parameters
    ----------
    gains : ObserverGains
        The designed filter.
    noise_std : dict of str to float
        Noise standard deviation of the measured channels (SI), as
        :func:`observer_error_covariance`.
    displacement, velocity : ndarray, shape (n_samples,)
        The observer's estimates [m], [m/s].
    force : ndarray, shape (n_samples,)
        Measured force [N].
    used : ndarray of bool, shape (n_samples,), optional
        Samples past the start-up transient (default: all).

    Returns
    -------
    list of str
        :func:`moment_warnings` of these samples' :class:`StateMoments`.
    """
    used = slice(None) if used is None else used
    moments = StateMoments.of(displacement[used], velocity[used], np.asarray(force)[used])
    return moment_warnings(gains, noise_std, moments)


def moment_warnings(gains: ObserverGains, noise_std: dict, moments: StateMoments) -> list[str]:
    """The damping-bias warning from the moments of the settled samples (every engine).

    Parameters
    ----------
    gains : ObserverGains
        The designed filter.
    noise_std : dict of str to float
        Noise standard deviation of the measured channels (SI).
    moments : StateMoments
        Of the observer's x, x' and the measured F over the samples past the start-up
        transient.

    Returns
    -------
    list of str
        One warning when the damping of the record's equivalent linear joint (F on x, x')
        is predicted biased by more than ``DAMPING_BIAS_WARNING``; empty otherwise.
    """
    if moments.count == 0 or not all(np.isfinite(list(noise_std.values()))):
        return []
    errors = observer_error_covariance(gains, noise_std)[:2, :2]
    state_covariance = moments.centred[:2, :2] / moments.count
    coupling = moments.centred[:2, 2] / moments.count
    try:
        stiffness, damping = np.linalg.solve(state_covariance, coupling)
        bias = linear_coefficient_bias(state_covariance, errors, [stiffness, damping])
    except np.linalg.LinAlgError:
        return []
    if not damping > 0:
        return []
    relative = float(bias[1] / (damping - bias[1]))  # of the true damping
    if not abs(relative) > DAMPING_BIAS_WARNING:
        return []
    velocity_noise = float(np.sqrt(errors[1, 1]))
    share = velocity_noise / float(np.sqrt(state_covariance[1, 1]))
    direction = "low" if relative < 0 else "high"
    source = "measurement" if "velocity" in gains.outputs else "displacement"
    return [
        f"observer velocity carries {source} noise (std {velocity_noise:.3g} m/s, "
        f"{100 * share:.2g} % of the velocity's) correlated with the displacement's "
        f"error: damping coefficients are biased {direction} by about "
        f"{100 * abs(relative):.2g} % (the record's equivalent linear joint; the "
        "inertia's share adds to it); the smoother (the default estimator) does not "
        "have this bias"
    ]
