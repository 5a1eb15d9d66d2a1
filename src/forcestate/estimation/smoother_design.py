"""Kinematic model and steady-state gain design of the Kalman filter and RTS smoother.

See :mod:`forcestate.estimation.smoother` for the model.  The gains are designed once
(one discrete Riccati and one discrete Lyapunov equation) and carried, with their real
modal forms, in a frozen :class:`SmootherGains`.

Only numpy on the default path: the process noise in closed form (equal to Van Loan's
matrix exponential to rounding), the Riccati equation by the eigenvector method with a
residual check (structure-preserving doubling when that check fails, and scipy's
``solve_discrete_are``, imported lazily, only when doubling fails too) and the Lyapunov
equation by scipy's own direct method for small matrices (:func:`discrete_lyapunov`).
Importing ``scipy.linalg`` costs a fresh command 0.4-0.55 s of CPU on the test machine;
the tests compare each piece with scipy.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from forcestate.errors import InputError
from forcestate.recording import check_sample_rate

CHANNELS = ("displacement", "velocity", "acceleration")
_UNITS = {"displacement": "m", "velocity": "m/s", "acceleration": "m/s^2"}
_ORDER = {"displacement": 0, "velocity": 1, "acceleration": 2}  # time derivative order


@dataclass(frozen=True)
class SmootherGains:
    """A designed steady-state Kalman filter and RTS smoother.

    Attributes
    ----------
    sample_rate : float
        Sample rate fs [Hz].
    channels : tuple of str
        Measured channels, in the order of the measurement rows.
    noise_std : tuple of float
        Noise standard deviation of each channel [m], [m/s], [m/s^2].
    jerk_intensity : float
        White-jerk intensity q [m^2/s^5].
    bias_state : bool
        Whether the accelerometer-bias state is included.
    bias_frequency, drift_frequency : float or None
        Bias separation frequency f_b and drift high-pass cut-off f_c [Hz], when used.
    transition : ndarray, shape (n_states, n_states)
        Discrete transition F (SI).
    observation : ndarray, shape (n_rows, n_states)
        Measurement matrix H; a last row ``x = 0`` is the drift pseudo-measurement.
    kalman_gain : ndarray, shape (n_states, n_rows)
        Steady-state Kalman gain K (SI).
    smoother_gain : ndarray, shape (n_states, n_states)
        RTS gain G.
    process_covariance : ndarray, shape (n_states, n_states)
        Discrete process-noise covariance Q (SI).
    predicted_covariance, filtered_covariance, smoothed_covariance : ndarray
        Steady-state covariances P, P_f, P_s, shape (n_states, n_states) (SI).
    settle_samples : int
        Samples at each end where the estimates are filter quality, not smoother quality.
    estimated : tuple of str
        Which of ``noise_std`` (by channel name) and ``jerk_intensity`` were estimated.
    noise_methods : tuple of (str, str)
        (channel, method) for each estimated noise level: ``"spectrum"`` (above the
        excitation band) or ``"fourth difference"``.
    """

    sample_rate: float
    channels: tuple[str, ...]
    noise_std: tuple[float, ...]
    jerk_intensity: float
    bias_state: bool
    bias_frequency: float | None
    drift_frequency: float | None
    transition: np.ndarray
    observation: np.ndarray
    kalman_gain: np.ndarray
    smoother_gain: np.ndarray
    process_covariance: np.ndarray
    predicted_covariance: np.ndarray
    filtered_covariance: np.ndarray
    smoothed_covariance: np.ndarray
    settle_samples: int
    estimated: tuple[str, ...] = ()
    noise_methods: tuple[tuple[str, str], ...] = ()
    _modal: dict[str, object] = field(default_factory=dict, repr=False, compare=False)

    @property
    def n_states(self) -> int:
        return self.transition.shape[0]

    @property
    def std(self) -> dict:
        """Steady-state smoothed standard deviations [m], [m/s], [m/s^2] by state name."""
        sd = np.sqrt(np.diag(self.smoothed_covariance))
        out = {name: float(sd[i]) for i, name in enumerate(CHANNELS)}
        if self.bias_state:
            out["bias"] = float(sd[3])
        return out

    def to_dict(self) -> dict:
        return {
            "channels": list(self.channels),
            "noise_std": {
                name: {
                    "value": value,
                    "unit": _UNITS[name],
                    "estimated": name in self.estimated,
                    "method": dict(self.noise_methods).get(name, "given"),
                }
                for name, value in zip(self.channels, self.noise_std, strict=True)
            },
            "jerk_intensity": {
                "value": self.jerk_intensity,
                "unit": "m^2/s^5",
                "estimated": "jerk_intensity" in self.estimated,
            },
            "bias_frequency": None
            if self.bias_frequency is None
            else {"value": self.bias_frequency, "unit": "Hz"},
            "drift_frequency": None
            if self.drift_frequency is None
            else {"value": self.drift_frequency, "unit": "Hz"},
            "settle_samples": self.settle_samples,
            "std": self.std,
        }


def _positive(value, name: str) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {value!r}") from None
    if not np.isfinite(value) or value <= 0.0:
        raise InputError(f"{name} must be finite and positive, got {value!r}")
    return value


def _real_modal(matrix: np.ndarray, eig: tuple | None = None):
    """Real block-diagonal form matrix = V B V^-1 as (V, V^-1, blocks); ``eig``: the
    ``numpy.linalg.eig`` of ``matrix`` when the caller has it."""
    values, vectors = np.linalg.eig(matrix) if eig is None else eig
    columns, blocks, done = [], [], np.zeros(values.size, dtype=bool)
    for i, lam in enumerate(values):
        if done[i]:
            continue
        done[i] = True
        if abs(lam.imag) <= 1e-13 * max(abs(lam), 1e-300):
            blocks.append((len(columns), np.array([[lam.real]])))
            columns.append(np.real(vectors[:, i]))
            continue
        partner = np.argmin(np.where(done, np.inf, np.abs(values - np.conj(lam))))
        done[partner] = True
        vec = vectors[:, i] if lam.imag > 0 else vectors[:, partner]
        lam = lam if lam.imag > 0 else np.conj(lam)
        blocks.append((len(columns), np.array([[lam.real, lam.imag], [-lam.imag, lam.real]])))
        columns += [vec.real, vec.imag]
    basis = np.column_stack(columns)
    if np.linalg.cond(basis) > 1e10:
        raise InputError("the smoother design is numerically defective; change the noise levels")
    return basis, np.linalg.inv(basis), tuple(blocks)


def _block_magnitude(block: np.ndarray) -> float:
    """|eigenvalue| of a 1x1 block or a 2x2 coupled block [[a, b], [-b, a]]: hypot(a, b)
    (what ``numpy.linalg.eigvals`` gives to an ulp, at a tenth of its cost)."""
    if block.shape[0] == 1:
        return abs(float(block[0, 0]))
    return float(np.hypot(block[0, 0], block[0, 1]))


def _decay_samples(specs, tolerance: float, faster_than: float = 0.0) -> int:
    """Samples for the slowest mode decaying faster than ``faster_than`` [rad/sample]."""
    rates = [-np.log(max(_block_magnitude(b), 1e-300)) for _, b in specs]
    rates = [r for r in rates if r > faster_than] or rates
    return int(np.ceil(np.log(1.0 / tolerance) / max(min(rates), 1e-15)))


def _transition(n: int) -> np.ndarray:
    """Kinematic transition over one sample in scaled units (time in samples)."""
    f = np.eye(n)
    f[0, 1] = f[1, 2] = 1.0
    f[0, 2] = 0.5
    return f


def _doubling_dare(a, b, q, r, max_iterations: int = 200) -> np.ndarray:
    """X = a^T X a - a^T X b (r + b^T X b)^-1 b^T X a + q by structure-preserving doubling.

    Quadratically convergent and robust where the Schur method of ``solve_discrete_are``
    fails on a pseudo-measurement many decades noisier than the real ones.
    """
    n = a.shape[0]
    ak, gk, hk = a.copy(), b @ np.linalg.solve(r, b.T), q.copy()
    for _ in range(max_iterations):
        w = np.eye(n) + gk @ hk
        w_a = np.linalg.solve(w, ak)
        w_g = np.linalg.solve(w, gk)
        h_next = hk + ak.T @ hk @ w_a
        gk = gk + ak @ w_g @ ak.T
        ak = ak @ w_a
        gk, h_next = 0.5 * (gk + gk.T), 0.5 * (h_next + h_next.T)
        change = np.max(np.abs(h_next - hk))
        hk = h_next
        if change <= 1e-14 * max(np.max(np.abs(hk)), 1e-300):
            break
    residual = a.T @ hk @ a - hk + q
    residual -= a.T @ hk @ b @ np.linalg.solve(r + b.T @ hk @ b, b.T @ hk @ a)
    if not np.all(np.isfinite(hk)) or np.max(np.abs(residual)) > 1e-8 * np.max(np.abs(hk)):
        raise InputError(
            "the smoother design failed (DARE); check the noise levels and jerk intensity"
        )
    return hk


def _dare_constants(a, b, r) -> tuple:
    """(a^-T, g a^-T), g = b r^-1 b^T: what :func:`_eigen_dare` forms from ``a``, ``b``
    and ``r`` alone, for calls that share them (the pole placement's)."""
    g = b @ np.linalg.solve(r, b.T)
    a_inv_t = np.linalg.inv(a).T
    return a_inv_t, g @ a_inv_t


def _eigen_dare(
    a, b, q, r, tolerance: float = 1e-10, constants: tuple | None = None
) -> np.ndarray | None:
    """X = a^T X a - a^T X b (r + b^T X b)^-1 b^T X a + q from the stable eigenvectors.

    The eigenvector method (Laub 1979, for an invertible ``a``) on the 2n x 2n symplectic
    matrix: 0.1 ms for n = 4 where ``solve_discrete_are`` takes about 1 ms, to 1e-9 or
    better relative.  None when its residual exceeds ``tolerance`` of the solution's
    largest entry (nearly coincident reciprocal eigenvalues); the caller then takes
    another method.  ``constants``: :func:`_dare_constants` of ``a``, ``b``, ``r``.
    """
    n = a.shape[0]
    a_inv_t, g_a = _dare_constants(a, b, r) if constants is None else constants
    symplectic = np.empty((2 * n, 2 * n))  # [[a + g a^-T q, -g a^-T], [-a^-T q, a^-T]]
    symplectic[:n, :n] = a + g_a @ q
    symplectic[:n, n:] = -g_a
    symplectic[n:, :n] = -a_inv_t @ q
    symplectic[n:, n:] = a_inv_t
    values, vectors = np.linalg.eig(symplectic)
    stable = np.argsort(np.abs(values))[:n]
    try:
        x = np.real(np.linalg.solve(vectors[:n, stable].T, vectors[n:, stable].T).T)
    except np.linalg.LinAlgError:
        return None
    x = 0.5 * (x + x.T)
    residual = a.T @ x @ a - x + q
    residual -= a.T @ x @ b @ np.linalg.solve(r + b.T @ x @ b, b.T @ x @ a)
    scale = max(float(np.max(np.abs(x))), 1e-300)
    if not np.all(np.isfinite(x)) or np.max(np.abs(residual)) > tolerance * scale:
        return None
    return x


def process_noise(n: int, q_jerk: float, q_bias: float) -> tuple[np.ndarray, np.ndarray]:
    """Transition F and process-noise covariance Q over one sample (scaled units).

    The exact discretisation of white jerk of intensity ``q_jerk`` (and, with ``n = 4``,
    a bias random walk of intensity ``q_bias``) in closed form: Q = q [[1/20, 1/8, 1/6],
    [1/8, 1/3, 1/2], [1/6, 1/2, 1]] (time in samples), equal to Van Loan's matrix
    exponential (``scipy.linalg.expm``) to rounding (tests/test_smoother_linalg.py).

    Returns
    -------
    transition : ndarray, shape (n, n)
    covariance : ndarray, shape (n, n)
    """
    qd = np.zeros((n, n))
    qd[:3, :3] = q_jerk * np.array(
        [[1 / 20, 1 / 8, 1 / 6], [1 / 8, 1 / 3, 1 / 2], [1 / 6, 1 / 2, 1.0]]
    )
    if n == 4:
        qd[3, 3] = q_bias
    return _transition(n), qd


def discrete_lyapunov(a: np.ndarray, q: np.ndarray) -> np.ndarray:
    """X = a X a^T + q for a small real ``a`` (n < 10), by the direct Kronecker solve.

    What ``scipy.linalg.solve_discrete_lyapunov`` does for n < 10 (its ``direct`` method:
    (I - a (x) a) vec X = vec q, one LAPACK ``gesv``), here with numpy so the design does
    not import scipy.linalg; equal to scipy's to rounding (tests/test_smoother_linalg.py).

    Parameters
    ----------
    a : ndarray, shape (n, n)
    q : ndarray, shape (n, n)

    Returns
    -------
    ndarray, shape (n, n)
    """
    lhs = np.eye(a.shape[0] ** 2) - np.kron(a, a)
    return np.linalg.solve(lhs, q.reshape(-1)).reshape(q.shape)


def _kalman(
    n: int,
    q_jerk: float,
    q_bias: float,
    hs: np.ndarray,
    rs: np.ndarray,
    fast: bool = False,
    constants: tuple | None = None,
):
    """Steady-state prediction covariance, Kalman gain and filter matrix (scaled units).

    The process noise in closed form (:func:`process_noise`), the Riccati equation by the
    eigenvector method (:func:`_eigen_dare`) when its residual is at rounding level, else
    by doubling (:func:`_doubling_dare`, numpy), else by
    ``scipy.linalg.solve_discrete_are`` (imported here, only then).  The extreme trial
    bands of the jerk search (scaled jerk 1e-21) take doubling, which agrees with the
    Schur method there to 2e-7 of the largest entry (scores 6e4 times the best).
    ``fast`` (the trial designs of the jerk search): the eigenvector solution is kept
    with a residual up to 1e-10 of its largest entry; the final design keeps it only up
    to 1e-13 and otherwise takes doubling (an acceleration-only design: eigenvectors
    2e-11, doubling 2e-15, 1.6e-9 apart).  ``constants``: :func:`_dare_constants` of
    (F^T, H^T, R), shared by the pole placement's calls.
    """
    fs_, qd = process_noise(n, q_jerk, q_bias)
    pred = _eigen_dare(fs_.T, hs.T, qd, rs, 1e-10 if fast else 1e-13, constants)
    if pred is None:  # nearly coincident reciprocal eigenvalues (the extreme trial bands)
        try:
            pred = _doubling_dare(fs_.T, hs.T, qd, rs)
        except InputError:  # its residual check failed: the Schur method, lazily imported
            from scipy import linalg  # only here: its import costs 0.4-0.55 s

            pred = linalg.solve_discrete_are(fs_.T, hs.T, qd, rs)
    pred = 0.5 * (pred + pred.T)
    ks = np.linalg.solve(hs @ pred @ hs.T + rs, hs @ pred).T
    return pred, ks, (np.eye(n) - ks @ hs) @ fs_, qd


@dataclass(frozen=True)
class ScaledModel:
    """The smoother's model in scaled units (time in samples, lengths in ``length_scale``).

    Attributes
    ----------
    channels : tuple of str
        Measured channels, in the order of the measurement rows.
    sigma : ndarray, shape (n_channels,)
        Noise standard deviations (SI).
    n_states : int
        3, or 4 with the bias state.
    length_scale : float
        c [m]: the first channel's noise in displacement units over one sample.
    jerk : float
        Scaled jerk intensity q h^5 / c^2.
    observation : ndarray, shape (n_rows, n_states)
        Measurement rows (the drift pseudo-measurement last, without displacement).
    noise_covariance : ndarray, shape (n_rows, n_rows)
        Scaled measurement noise covariance R (diagonal).
    bias_rate, drift_rate : float or None
        w_b and w_c [rad/sample], when used.
    info : dict of str to float
        1 / scaled noise variance by channel.
    """

    channels: tuple[str, ...]
    sigma: np.ndarray
    n_states: int
    length_scale: float
    jerk: float
    observation: np.ndarray
    noise_covariance: np.ndarray
    bias_rate: float | None
    drift_rate: float | None
    info: dict[str, float]

    @property
    def slow_rate(self) -> float:
        """The slow bias or drift rate [rad/sample] (0 when neither is modelled)."""
        return self.bias_rate or self.drift_rate or 0.0


def scaled_model(
    sample_rate: float,
    noise_std: dict,
    jerk_intensity: float,
    *,
    bias_frequency: float | None = None,
    drift_frequency: float | None = None,
    bias_state: bool | None = None,
) -> ScaledModel:
    """The checked model of :func:`smoother_gains` in scaled units (same parameters)."""
    h = 1.0 / check_sample_rate(sample_rate)
    channels = tuple(name for name in CHANNELS if name in noise_std)
    unknown = set(noise_std) - set(CHANNELS)
    if unknown or not channels:
        raise InputError(
            f"smoother channels must be a non-empty subset of {', '.join(CHANNELS)}"
            f"; got {', '.join(map(str, noise_std)) or 'none'}"
        )
    sigma = np.array([_positive(noise_std[name], f"{name} noise std") for name in channels])
    q = _positive(jerk_intensity, "jerk intensity")
    if bias_state is None:
        bias_state = "acceleration" in channels and len(channels) > 1
    if bias_state and ("acceleration" not in channels or len(channels) == 1):
        raise InputError("a bias state needs an acceleration and a displacement or velocity")
    n = 4 if bias_state else 3
    # scaled units: time in samples, lengths in c, so every matrix is O(1)
    c = sigma[0] * h ** _ORDER[channels[0]]
    scaled_sigma = np.array(
        [s * h ** _ORDER[name] / c for s, name in zip(sigma, channels, strict=True)]
    )
    rows = []
    for name in channels:
        row = np.zeros(n)
        row[_ORDER[name]] = 1.0
        if name == "acceleration" and bias_state:
            row[3] = 1.0
        rows.append(row)
    variances = list(scaled_sigma**2)
    info = {name: 1.0 / s**2 for name, s in zip(channels, scaled_sigma, strict=True)}
    wb = wc = None
    if bias_state:
        if bias_frequency is None:
            raise InputError(
                "bias_frequency [Hz] is needed: the acceleration bias state is separated "
                "below it (smoother_states uses 0.1 x the force's lowest frequency)"
            )
        wb = 2.0 * np.pi * _positive(bias_frequency, "bias frequency") * h
    if "displacement" not in channels:
        if drift_frequency is None:
            raise InputError(
                "drift_frequency [Hz] is needed without a displacement channel: the "
                "integrated motion is high-passed there (smoother_states uses 0.25 x the "
                "force's lowest frequency)"
            )
        wc = 2.0 * np.pi * _positive(drift_frequency, "drift frequency") * h
        pseudo = wc**2 * info.get("velocity", 0.0) + wc**4 * info.get("acceleration", 0.0)
        row = np.zeros(n)
        row[0] = 1.0
        rows.append(row)
        variances.append(1.0 / pseudo)
    return ScaledModel(
        channels=channels,
        sigma=sigma,
        n_states=n,
        length_scale=float(c),
        jerk=q * h**5 / c**2,
        observation=np.array(rows),
        noise_covariance=np.diag(variances),
        bias_rate=wb,
        drift_rate=wc,
        info=info,
    )


def placed_kalman(model: ScaledModel, bias_start: float | None = None, fast: bool = False):
    """Kalman design with the bias intensity placing the slowest pole at w_b.

    First guess: bias spectrum = displacement/velocity-implied acceleration noise at w_b
    (or ``bias_start``), then scaled (the bias pole moves as sqrt(q_b)) until the slowest
    pole sits at w_b.  Returns ``(pred, ks, forward_matrix, qd, q_bias)`` (scaled units).
    """
    n, hs, rs = model.n_states, model.observation, model.noise_covariance
    constants = _dare_constants(_transition(n).T, hs.T, rs)
    q_bias = 0.0
    if model.bias_rate is not None:
        wb, info = model.bias_rate, model.info
        lowfreq = info.get("displacement", 0.0) / wb**4 + info.get("velocity", 0.0) / wb**2
        q_bias = wb**2 / lowfreq if bias_start is None else float(bias_start)
        for _ in range(8):
            pred, ks, forward_matrix, _ = _kalman(n, model.jerk, q_bias, hs, rs, fast, constants)
            slowest = -np.log(np.max(np.abs(np.linalg.eigvals(forward_matrix))))
            ratio = wb / max(slowest, 1e-300)
            q_bias *= min(ratio, 1e4) ** 2  # at most 1e8 a step (no overflow)
            if abs(np.log(ratio)) < 1e-2:
                break
    pred, ks, forward_matrix, qd = _kalman(n, model.jerk, q_bias, hs, rs, fast, constants)
    return pred, ks, forward_matrix, qd, q_bias


def smoother_gains(
    sample_rate: float,
    noise_std: dict,
    jerk_intensity: float,
    *,
    bias_frequency: float | None = None,
    drift_frequency: float | None = None,
    bias_state: bool | None = None,
    estimated: tuple = (),
    noise_methods: tuple = (),
    _filter_only: bool = False,
    _bias_start: float | None = None,
) -> SmootherGains:
    """Design the steady-state Kalman filter and RTS smoother.

    Parameters
    ----------
    sample_rate : float
        Sample rate fs [Hz].
    noise_std : dict of str to float
        Noise standard deviation per measured channel (``displacement`` [m], ``velocity``
        [m/s], ``acceleration`` [m/s^2]); the keys are the measured channels.
    jerk_intensity : float
        White-jerk intensity q [m^2/s^5].
    bias_frequency : float, optional
        Bias separation frequency f_b [Hz]; needed with the bias state.
    drift_frequency : float, optional
        Drift high-pass cut-off f_c [Hz]; needed without a displacement channel.
    bias_state : bool, optional
        Include the accelerometer bias; default: when an acceleration is measured with a
        displacement or velocity.
    estimated : tuple of str
        Names of the values that were estimated from data (reported only).
    noise_methods : tuple of (str, str)
        How each estimated noise level was found (reported only).
    _bias_start : float, optional
        First guess of the bias intensity of the pole placement (scaled units): a nearby
        trial's ``_modal["q_bias"]`` in the jerk search, which then takes fewer steps.

    Returns
    -------
    SmootherGains
    """
    fs = check_sample_rate(sample_rate)
    h = 1.0 / fs
    model = scaled_model(
        fs,
        noise_std,
        jerk_intensity,
        bias_frequency=bias_frequency,
        drift_frequency=drift_frequency,
        bias_state=bias_state,
    )
    channels, sigma, n, hs = model.channels, model.sigma, model.n_states, model.observation
    rs, c, q = model.noise_covariance, model.length_scale, _positive(jerk_intensity, "jerk")
    bias_state = n == 4
    bias_frequency = bias_frequency if bias_state else None
    drift_frequency = drift_frequency if model.drift_rate is not None else None
    pred, ks, forward_matrix, qd, q_bias = placed_kalman(model, _bias_start)
    fs_ = _transition(n)
    filt = (np.eye(n) - ks @ hs) @ pred
    v, v_inv, forward = _real_modal(forward_matrix)
    slow = model.slow_rate
    modal = {
        "scale": c * h ** -np.array([0, 1, 2, 2][:n], dtype=float),
        "input_scale": np.array([c * h ** -_ORDER[name] for name in channels]),
        "v": v,
        "v_inv": v_inv,
        "forward": forward,
        "forward_inputs": v_inv @ ks[:, : len(channels)],
        "transition": fs_,
        "observation": hs,
        "n_measured": len(channels),
        "q_bias": q_bias,
        "innovation": hs @ pred @ hs.T + rs,
        "warm": min(_decay_samples(forward, 1e-8), 1 << 20),
    }
    dmat = np.diag(modal["scale"])
    gs = filt @ fs_.T @ np.linalg.inv(pred)
    smoothed = np.full((n, n), np.nan)
    settle = _decay_samples(forward, 1e-3, faster_than=1.5 * slow)
    if not _filter_only:
        w, w_inv, backward = _real_modal(gs)
        smoothed = discrete_lyapunov(gs, filt - gs @ pred @ gs.T)
        smoothed = 0.5 * (smoothed + smoothed.T)
        modal.update(
            w=w,
            backward=backward,
            predicted=pred,
            smoothed=smoothed,
            backward_inputs=w_inv @ (np.eye(n) - gs @ fs_) @ v,
            terminal=w_inv @ fs_ @ v,
        )
        # estimates near either end are filter quality over the smoother's memory; the slow
        # bias/drift mode is left out (warm-started, its error is at the filter's level)
        settle = max(settle, _decay_samples(backward, 1e-3, faster_than=1.5 * slow))
    out_scale = np.diag(np.concatenate([modal["input_scale"], [c] * (hs.shape[0] - len(channels))]))
    return SmootherGains(
        sample_rate=fs,
        channels=channels,
        noise_std=tuple(float(s) for s in sigma),
        jerk_intensity=q,
        bias_state=bool(bias_state),
        bias_frequency=None if bias_frequency is None else float(bias_frequency),
        drift_frequency=None if drift_frequency is None else float(drift_frequency),
        transition=dmat @ fs_ @ np.linalg.inv(dmat),
        observation=hs,
        kalman_gain=dmat @ ks @ np.linalg.inv(out_scale),
        smoother_gain=dmat @ gs @ np.linalg.inv(dmat),
        process_covariance=dmat @ qd @ dmat,
        predicted_covariance=dmat @ pred @ dmat,
        filtered_covariance=dmat @ filt @ dmat,
        smoothed_covariance=dmat @ smoothed @ dmat,
        settle_samples=int(settle),
        estimated=tuple(estimated),
        noise_methods=tuple(noise_methods),
        _modal=modal,
    )
