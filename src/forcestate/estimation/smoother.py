"""Steady-state Kalman filter and Rauch-Tung-Striebel smoother for any set of motion sensors.

Model
-----
A kinematic state s = [x, x', x'' (, beta)] driven by white jerk of intensity q [m^2/s^5];
beta is the accelerometer bias, a slow random walk, present when an acceleration is
measured together with a displacement or a velocity.  Any non-empty subset of
displacement x_m = x, velocity v_m = x' and acceleration a_m = x'' + beta is measured, each
with white noise of its own standard deviation.  The model is discretised exactly (Van
Loan).  Its steady-state Kalman gain K comes from one ``solve_discrete_are``, the RTS
gain G = P_f F^T P^-1 and the smoothed covariance P_s from one discrete Lyapunov
equation.  A fixed-interval smoother is zero-phase: no lag between states and force.

Application as IIR filters
--------------------------
With constant gains the filter s_k = (I - K H) F s_{k-1} + K y_k and the smoother
t_k = G t_{k+1} + (I - G F) s_k are linear time-invariant.  Both are put in real modal
(block-diagonal) form; each 1x1 or 2x2 block is run with one ``scipy.signal.sosfilt``
call on its inputs (all-pole section) plus a one-tap FIR.  The forward pass runs over
time, the backward pass over reversed time.  A state carried between blocks enters as an
impulse on the block's first input sample, so chunked and whole-record application agree
to rounding.  :func:`smooth_chunks` streams a record that does not fit in memory in two
passes: forward over the chunks keeping only the filter state at each chunk boundary, then
over the chunks in reverse, recomputing each chunk's forward states from its boundary
state and running the backward pass with the carried smoother state.

Start and end
-------------
The backward pass starts from the exact RTS terminal condition (the filtered state).  The
forward pass is warm-started by running the same filter over the first samples in reverse
time (the kinematic model is time-reversible with x' -> -x') over the first samples (until
its slowest mode has decayed to 1e-8, at most 2^20 samples, read across the first chunks), so
the start carries only a filter-quality error instead of a start-up transient.

Noise levels and jerk intensity
-------------------------------
Unknown noise standard deviations are estimated from each channel's high-frequency noise
floor: the robust (MAD) standard deviation of the fourth difference divided by sqrt(70).
An unknown jerk intensity maximises the innovation likelihood of the steady-state filter
by a bounded 1-D search over log q.  Both are reported in :class:`SmootherGains`.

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

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import linalg, optimize, signal

from forcestate.errors import InputError
from forcestate.recording import check_sample_rate, check_signal

CHANNELS = ("displacement", "velocity", "acceleration")
_UNITS = {"displacement": "m", "velocity": "m/s", "acceleration": "m/s^2"}
_ORDER = {"displacement": 0, "velocity": 1, "acceleration": 2}  # time derivative order
BLOCK_SIZE = 1 << 16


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
    """

    sample_rate: float
    channels: tuple
    noise_std: tuple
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
    estimated: tuple = ()
    _modal: dict = field(default_factory=dict, repr=False, compare=False)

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
                name: {"value": value, "unit": _UNITS[name], "estimated": name in self.estimated}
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


def _real_modal(matrix: np.ndarray):
    """Real block-diagonal form matrix = V B V^-1 as (V, V^-1, blocks)."""
    values, vectors = np.linalg.eig(matrix)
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
    specs = []
    for start, block in blocks:
        if block.shape[0] == 1:
            sos = np.array([[1.0, 0.0, 0.0, 1.0, -block[0, 0], 0.0]])
        else:
            sos = np.array([[1.0, 0.0, 0.0, 1.0, -np.trace(block), np.linalg.det(block)]])
        specs.append((start, block, sos))
    return basis, np.linalg.inv(basis), tuple(specs)


def _run_modal(specs, inputs: np.ndarray, state: np.ndarray) -> np.ndarray:
    """w_k = B w_{k-1} + e_k for block-diagonal B, from w_{-1} = ``state``; inputs (n, N)."""
    e = np.ascontiguousarray(inputs, dtype=float)  # modified in place: pass a fresh array
    out = np.empty_like(e)
    for start, block, sos in specs:
        rows = slice(start, start + block.shape[0])
        e[rows, 0] += block @ state[rows]
        g = signal.sosfilt(sos, e[rows], axis=-1)
        if block.shape[0] == 1:
            out[rows] = g
            continue
        (b11, b12), (b21, b22) = block
        out[start] = g[0]
        out[start, 1:] += b12 * g[1, :-1] - b22 * g[0, :-1]
        out[start + 1] = g[1]
        out[start + 1, 1:] += b21 * g[0, :-1] - b11 * g[1, :-1]
    return out


def _decay_samples(specs, tolerance: float, faster_than: float = 0.0) -> int:
    """Samples for the slowest mode decaying faster than ``faster_than`` [rad/sample]."""
    rates = [-np.log(max(float(np.max(np.abs(np.linalg.eigvals(b)))), 1e-300)) for _, b, _ in specs]
    rates = [r for r in rates if r > faster_than] or rates
    return int(np.ceil(np.log(1.0 / tolerance) / max(min(rates), 1e-15)))


def _transition(n: int) -> np.ndarray:
    """Kinematic transition over one sample in scaled units (time in samples)."""
    f = np.eye(n)
    f[0, 1] = f[1, 2] = 1.0
    f[0, 2] = 0.5
    return f


def _kalman(n: int, q_jerk: float, q_bias: float, hs: np.ndarray, rs: np.ndarray):
    """Steady-state prediction covariance, Kalman gain and filter matrix (scaled units)."""
    a = np.zeros((n, n))
    a[0, 1] = a[1, 2] = 1.0
    qc = np.zeros((n, n))
    qc[2, 2] = q_jerk
    if n == 4:
        qc[3, 3] = q_bias
    vanloan = linalg.expm(np.block([[-a, qc], [np.zeros((n, n)), a.T]]))
    fs_ = vanloan[n:, n:].T
    qd = fs_ @ vanloan[:n, n:]
    qd = 0.5 * (qd + qd.T)
    try:
        pred = linalg.solve_discrete_are(fs_.T, hs.T, qd, rs)
    except (np.linalg.LinAlgError, ValueError):
        raise InputError(
            "the smoother design failed (DARE); check the noise levels and jerk intensity"
        ) from None
    pred = 0.5 * (pred + pred.T)
    ks = linalg.solve(hs @ pred @ hs.T + rs, hs @ pred, assume_a="pos").T
    return pred, ks, (np.eye(n) - ks @ hs) @ fs_, qd


def smoother_gains(
    sample_rate: float,
    noise_std: dict,
    jerk_intensity: float,
    *,
    bias_frequency: float | None = None,
    drift_frequency: float | None = None,
    bias_state: bool | None = None,
    estimated: tuple = (),
    _filter_only: bool = False,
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

    Returns
    -------
    SmootherGains
    """
    fs = check_sample_rate(sample_rate)
    h = 1.0 / fs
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
    first = channels[0]
    c = sigma[0] * h ** _ORDER[first]
    scaled_sigma = np.array(
        [s * h ** _ORDER[name] / c for s, name in zip(sigma, channels, strict=True)]
    )
    qs = q * h**5 / c**2
    rows = []
    for name in channels:
        row = np.zeros(n)
        row[_ORDER[name]] = 1.0
        if name == "acceleration" and bias_state:
            row[3] = 1.0
        rows.append(row)
    variances = list(scaled_sigma**2)
    info = {name: 1.0 / s**2 for name, s in zip(channels, scaled_sigma, strict=True)}
    wb = None
    if bias_state:
        wb = 2.0 * np.pi * _positive(bias_frequency, "bias frequency") * h
    else:
        bias_frequency = None
    if "displacement" not in channels:
        wc = 2.0 * np.pi * _positive(drift_frequency, "drift frequency") * h
        pseudo = wc**2 * info.get("velocity", 0.0) + wc**4 * info.get("acceleration", 0.0)
        row = np.zeros(n)
        row[0] = 1.0
        rows.append(row)
        variances.append(1.0 / pseudo)
    else:
        drift_frequency = None
    hs = np.array(rows)
    rs = np.diag(variances)
    q_bias = 0.0
    if bias_state:
        # first guess: bias spectrum = displacement/velocity-implied acceleration noise at wb,
        # then scale (the bias pole moves as sqrt(q_b)) until the slowest pole sits at wb
        lowfreq = info.get("displacement", 0.0) / wb**4 + info.get("velocity", 0.0) / wb**2
        q_bias = wb**2 / lowfreq
        for _ in range(8):
            pred, ks, forward_matrix, _ = _kalman(n, qs, q_bias, hs, rs)
            slowest = -np.log(np.max(np.abs(np.linalg.eigvals(forward_matrix))))
            ratio = wb / max(slowest, 1e-300)
            q_bias *= min(ratio**2, 1e8)
            if abs(np.log(ratio)) < 1e-2:
                break
    pred, ks, forward_matrix, qd = _kalman(n, qs, q_bias, hs, rs)
    fs_ = _transition(n)
    filt = (np.eye(n) - ks @ hs) @ pred
    v, v_inv, forward = _real_modal(forward_matrix)
    slow = wb if bias_state else (wc if "displacement" not in channels else 0.0)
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
        "innovation": hs @ pred @ hs.T + rs,
        "warm": min(_decay_samples(forward, 1e-8), 1 << 20),
    }
    dmat = np.diag(modal["scale"])
    gs = filt @ fs_.T @ np.linalg.inv(pred)
    smoothed = np.full((n, n), np.nan)
    settle = _decay_samples(forward, 1e-3, faster_than=1.5 * slow)
    if not _filter_only:
        w, w_inv, backward = _real_modal(gs)
        smoothed = linalg.solve_discrete_lyapunov(gs, filt - gs @ pred @ gs.T)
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
        _modal=modal,
    )


def _offsets(gains: SmootherGains, chunks: Sequence) -> np.ndarray:
    """Record means of velocity and acceleration removed when there is no displacement."""
    offsets = np.zeros(len(gains.channels))
    if gains.drift_frequency is None:
        return offsets
    total, count = np.zeros(len(gains.channels)), 0
    for index in range(len(chunks)):
        y = _scaled_inputs(gains, chunks[index], offsets=offsets)
        total += y.sum(axis=1)
        count += y.shape[1]
    return total / max(count, 1)


def _scaled_inputs(
    gains: SmootherGains, chunk: dict, length: int | None = None, *, offsets: np.ndarray
) -> np.ndarray:
    missing = [name for name in gains.channels if chunk.get(name) is None]
    if missing:
        raise InputError(
            f"the smoother was designed for {', '.join(gains.channels)}; "
            f"missing {', '.join(missing)}"
        )
    columns = [check_signal(chunk[name], name=name, length=length) for name in gains.channels]
    length = columns[0].size
    for name, column in zip(gains.channels, columns, strict=True):
        if column.size != length:
            raise InputError(
                f"has {column.size} samples but {gains.channels[0]} has {length}", channel=name
            )
    return np.vstack(columns) / gains._modal["input_scale"][:, None] - offsets[:, None]


def _forward(gains: SmootherGains, y: np.ndarray, state: np.ndarray) -> np.ndarray:
    modal = gains._modal
    return _run_modal(modal["forward"], modal["forward_inputs"] @ y, state)


def _warm_state(gains: SmootherGains, y: np.ndarray) -> np.ndarray:
    """Forward modal state w_{-1} from a reverse-time filter over the first samples."""
    modal = gains._modal
    n = gains.n_states
    length = min(y.shape[1], modal["warm"])
    flip = np.ones(n)
    flip[1] = -1.0
    yr = y[:, length - 1 :: -1].copy()
    yr[[i for i, name in enumerate(gains.channels) if name == "velocity"]] *= -1.0
    guess = np.zeros(n)  # crude start of the reverse run, from the raw samples
    for i, name in enumerate(gains.channels):
        guess[_ORDER[name]] = (-1.0 if name == "velocity" else 1.0) * yr[i, 0]
    start = modal["v_inv"] @ np.linalg.solve(modal["transition"], guess)
    reverse = _forward(gains, yr, start)[:, -1]
    state0 = flip * (modal["v"] @ reverse)
    return modal["v_inv"] @ np.linalg.solve(modal["transition"], state0)


def _backward(gains: SmootherGains, w: np.ndarray, state: np.ndarray | None):
    """Smoothed SI states (n, N) of a chunk and the carried backward state."""
    modal = gains._modal
    if state is None:
        state = modal["terminal"] @ w[:, -1]
    u = _run_modal(modal["backward"], modal["backward_inputs"] @ w[:, ::-1], state)[:, ::-1]
    return (modal["w"] @ u) * modal["scale"][:, None], u[:, 0]


def _result(gains: SmootherGains, states: np.ndarray) -> dict:
    return {
        "displacement": states[0],
        "velocity": states[1],
        "acceleration": states[2],
        "bias": states[3] if gains.bias_state else None,
    }


def smooth_chunks(gains: SmootherGains, chunks: Sequence, *, keep_forward: bool = False):
    """Smooth a record given as a sequence of chunks, streaming it twice.

    Parameters
    ----------
    gains : SmootherGains
        From :func:`smoother_gains` or :func:`design_smoother`.
    chunks : sequence of dict
        ``chunks[i]`` maps each of ``gains.channels`` to that chunk's samples (SI units),
        consecutive in time; indexing may load from disk (a list of ``numpy.memmap``
        slices works).  Every chunk is read twice: forward in order, then in reverse.
    keep_forward : bool
        Keep the forward states in memory instead of recomputing them on the second pass.

    Yields
    ------
    index : int
        Chunk index, from the last chunk to the first.
    estimates : dict
        ``displacement`` [m], ``velocity`` [m/s], ``acceleration`` [m/s^2] (bias removed)
        and ``bias`` [m/s^2] (None without the bias state), each shape (chunk_size,).
    """
    if gains._modal.get("backward") is None:
        raise InputError("these gains were designed for filtering only")
    if len(chunks) == 0:
        raise InputError("no chunks to smooth")
    boundary, kept = [], []
    state = None
    offsets = _offsets(gains, chunks)
    for index in range(len(chunks)):
        y = _scaled_inputs(gains, chunks[index], offsets=offsets)
        if state is None:  # warm start over the first samples, across chunks if need be
            pieces = [y]
            while sum(p.shape[1] for p in pieces) < gains._modal["warm"] and len(pieces) < len(
                chunks
            ):
                pieces.append(_scaled_inputs(gains, chunks[len(pieces)], offsets=offsets))
            state = _warm_state(gains, np.hstack(pieces))
        boundary.append(state)
        w = _forward(gains, y, state)
        state = w[:, -1]
        if keep_forward:
            kept.append(w)
    carried = None
    for index in reversed(range(len(chunks))):
        w = (
            kept.pop()
            if keep_forward
            else _forward(
                gains, _scaled_inputs(gains, chunks[index], offsets=offsets), boundary[index]
            )
        )
        states, carried = _backward(gains, w, carried)
        yield index, _result(gains, states)


def run_smoother(
    gains: SmootherGains,
    *,
    displacement=None,
    velocity=None,
    acceleration=None,
    block_size: int = BLOCK_SIZE,
) -> dict:
    """Apply the designed smoother to whole records.

    Parameters
    ----------
    gains : SmootherGains
        From :func:`smoother_gains` or :func:`design_smoother`.
    displacement, velocity, acceleration : ndarray, shape (n_samples,), optional
        Measured channels [m], [m/s], [m/s^2]; exactly those in ``gains.channels``.
    block_size : int
        Samples per internal block (memory use only; results agree to rounding).

    Returns
    -------
    dict
        ``displacement`` [m], ``velocity`` [m/s], ``acceleration`` [m/s^2] and ``bias``
        [m/s^2] (None without the bias state), each shape (n_samples,).
    """
    given = {"displacement": displacement, "velocity": velocity, "acceleration": acceleration}
    extra = [
        name for name, value in given.items() if value is not None and name not in gains.channels
    ]
    if extra:
        raise InputError(
            f"the smoother was designed for {', '.join(gains.channels)}, not {', '.join(extra)}"
        )
    arrays = {
        name: check_signal(given[name], name=name)
        for name in gains.channels
        if given[name] is not None
    }
    if len(arrays) != len(gains.channels):
        _scaled_inputs(gains, given, offsets=np.zeros(0))  # raises naming the missing one
    n_samples = arrays[gains.channels[0]].size
    keep_limit = 1 << 20  # longer records recompute the forward states (cache-friendlier)
    block_size = max(int(block_size), 1)
    starts = range(0, n_samples, block_size)
    chunks = [{name: a[s : s + block_size] for name, a in arrays.items()} for s in starts]
    out = np.empty((gains.n_states, n_samples))
    for index, result in smooth_chunks(gains, chunks, keep_forward=n_samples <= keep_limit):
        s = starts[index]
        for i, name in enumerate((*CHANNELS, "bias")[: gains.n_states]):
            out[i, s : s + block_size] = result[name]
    return _result(gains, out)


def noise_floor(values: np.ndarray) -> float:
    """White-noise standard deviation of a channel from its high-frequency floor.

    The robust (MAD) standard deviation of the fourth difference, divided by sqrt(70)
    (the gain of the fourth difference on white noise).  The signal's own fourth
    difference is (w h)^4 of its amplitude, negligible at 10 or more samples per cycle.
    """
    d4 = np.diff(np.asarray(values, dtype=float), 4)
    mad = float(np.median(np.abs(d4 - np.median(d4))))
    floor = 1e-12 * float(np.sqrt(np.mean(np.square(values)))) or 1e-300
    return max(1.482602218505602 * mad / np.sqrt(70.0), floor)


def lowest_test_frequency(force, sample_rate: float, fraction: float = 0.01) -> float:
    """Frequency [Hz] below which ``fraction`` of the force's (mean-removed) power lies."""
    force = np.asarray(force, dtype=float)
    spectrum = np.abs(np.fft.rfft(force - np.mean(force))) ** 2
    if spectrum.sum() == 0:
        raise InputError("the force channel is constant; it carries no excitation")
    freqs = np.fft.rfftfreq(force.size, 1.0 / sample_rate)
    cumulative = np.cumsum(spectrum) / spectrum.sum()
    return float(max(freqs[np.searchsorted(cumulative, fraction)], freqs[1]))


def _log_likelihood(gains: SmootherGains, y: np.ndarray) -> float:
    """Innovation log-likelihood of the steady-state filter (scaled units, constant dropped)."""
    modal = gains._modal
    w = _forward(gains, y, _warm_state(gains, y))
    s = modal["v"] @ w
    m = modal["n_measured"]  # the drift pseudo-measurement is left out
    hs, ss = modal["observation"][:m], modal["innovation"][:m, :m]
    e = y[:, 1:] - hs @ modal["transition"] @ s[:, :-1]
    skip = min(gains.settle_samples, e.shape[1] // 4)
    e = e[:, skip:]
    _, logdet = np.linalg.slogdet(ss)
    return float(-0.5 * (np.sum(e * np.linalg.solve(ss, e)) + e.shape[1] * logdet))


def _gcv(gains: SmootherGains, y: np.ndarray) -> float:
    """Generalised cross-validation score of the smoother on the measured rows."""
    chunk = {name: y[i] * gains._modal["input_scale"][i] for i, name in enumerate(gains.channels)}
    _, states = next(smooth_chunks(gains, [chunk], keep_forward=True))
    modal = gains._modal
    m = modal["n_measured"]
    ss = np.vstack([states[name] for name in (*CHANNELS, "bias")[: gains.n_states]])
    fitted = modal["observation"][:m] @ (ss / modal["scale"][:, None])
    weights = 1.0 / np.sqrt(
        np.diag(
            modal["innovation"] - modal["observation"] @ modal["predicted"] @ modal["observation"].T
        )[:m]
    )
    residual = (y - fitted) * weights[:, None]
    hat = np.sum(
        np.diag(modal["observation"] @ modal["smoothed"] @ modal["observation"].T)[:m] * weights**2
    )
    return float(np.mean(residual**2) / (1.0 - hat / m) ** 2)


def design_smoother(
    sample_rate: float,
    *,
    displacement=None,
    velocity=None,
    acceleration=None,
    noise_std: dict | None = None,
    jerk_intensity: float | None = None,
    bias_frequency: float | None = None,
    drift_frequency: float | None = None,
    jerk_method: str = "gcv",
    likelihood_samples: int = 1 << 17,
) -> SmootherGains:
    """Design the smoother for the channels given, estimating what is not given.

    Parameters
    ----------
    sample_rate : float
        Sample rate fs [Hz].
    displacement, velocity, acceleration : ndarray, shape (n_samples,), optional
        Measured channels [m], [m/s], [m/s^2]; those given are used (at least one).
    noise_std : dict of str to float, optional
        Known noise standard deviations by channel; the others are estimated with
        :func:`noise_floor`.
    jerk_intensity : float, optional
        White-jerk intensity q [m^2/s^5]; estimated by maximising the innovation
        likelihood (bounded search over log q) when not given.
    bias_frequency, drift_frequency : float, optional
        Bias separation and drift cut-off [Hz] (see the module notes); needed when used.
    likelihood_samples : int
        At most this many samples from the middle of the record enter the likelihood.

    Returns
    -------
    SmootherGains
    """
    fs = check_sample_rate(sample_rate)
    if jerk_method not in ("gcv", "likelihood"):
        raise InputError(f"jerk_method must be 'gcv' or 'likelihood', got {jerk_method!r}")
    given = {"displacement": displacement, "velocity": velocity, "acceleration": acceleration}
    arrays = {name: check_signal(v, name=name) for name, v in given.items() if v is not None}
    if not arrays:
        raise InputError("the smoother needs at least one motion channel")
    noise_std = dict(noise_std or {})
    unused = set(noise_std) - set(arrays)
    if unused:
        raise InputError(
            f"noise level given for {', '.join(sorted(unused))}, which is not measured"
        )
    estimated = [name for name in arrays if name not in noise_std]
    noise = {
        name: noise_std.get(name) or noise_floor(arrays[name])
        for name in CHANNELS
        if name in arrays
    }
    options = {"bias_frequency": bias_frequency, "drift_frequency": drift_frequency}
    if jerk_intensity is None:
        channels = [name for name in CHANNELS if name in arrays]
        n_samples = arrays[channels[0]].size
        start = max(0, (n_samples - likelihood_samples) // 2)
        segment = {name: arrays[name][start : start + likelihood_samples] for name in channels}
        # reference intensity: q at which the first channel alone gives a 0.1 rad/sample band
        first = channels[0]
        h = 1.0 / fs
        order = _ORDER[first]
        q_ref = 0.1 ** (6 - 2 * order) * noise[first] ** 2 * h ** (2 * order - 5)

        def cost(log_q):
            try:
                trial = smoother_gains(
                    fs,
                    noise,
                    q_ref * 10.0**log_q,
                    estimated=(),
                    _filter_only=jerk_method == "likelihood",
                    **options,
                )
            except InputError:
                return np.inf
            y = _scaled_inputs(trial, segment, offsets=_offsets(trial, [segment]))
            return -_log_likelihood(trial, y) if jerk_method == "likelihood" else _gcv(trial, y)

        best = optimize.minimize_scalar(
            cost, bounds=(-14.0, 10.0), method="bounded", options={"xatol": 0.05}
        )
        jerk_intensity = q_ref * 10.0**best.x
        estimated.append("jerk_intensity")
    return smoother_gains(fs, noise, jerk_intensity, estimated=tuple(estimated), **options)


def smoother_states(
    recording,
    *,
    noise_std: dict | None = None,
    jerk_intensity: float | None = None,
    bias_frequency: float | None = None,
    drift_frequency: float | None = None,
    jerk_method: str = "gcv",
    **_unused,
):
    """Estimator adapter: :class:`~forcestate.estimation.states.States` from a recording.

    The bias and drift frequencies default to 1/10 and 1/4 of the frequency below which
    1 % of the force power lies.
    """
    from forcestate.estimation.states import States

    channels = {name: recording.get(name) for name in CHANNELS if recording.get(name) is not None}
    low = lowest_test_frequency(recording.force, recording.sample_rate)
    bias_frequency = bias_frequency or 0.1 * low
    drift_frequency = drift_frequency or 0.25 * low
    gains = design_smoother(
        recording.sample_rate,
        noise_std=noise_std,
        jerk_intensity=jerk_intensity,
        bias_frequency=bias_frequency,
        drift_frequency=drift_frequency,
        jerk_method=jerk_method,
        **channels,
    )
    result = run_smoother(gains, **channels)
    warnings = []
    if gains.drift_frequency is not None:
        warnings.append(
            f"no displacement channel: the mean {'/'.join(channels)} was removed "
            f"and the states are high-passed at {gains.drift_frequency:.4g} Hz "
            "(-6 dB, zero phase); motion below that frequency is lost"
        )
    if gains.estimated:
        levels = ", ".join(
            f"{name} {value:.3g} {_UNITS[name]}"
            for name, value in zip(gains.channels, gains.noise_std, strict=True)
            if name in gains.estimated
        )
        warnings.append(
            f"smoother noise levels estimated from the data: {levels or 'none'}; "
            f"jerk intensity {gains.jerk_intensity:.3g} m^2/s^5"
            + (" (estimated)" if "jerk_intensity" in gains.estimated else "")
        )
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
    )
