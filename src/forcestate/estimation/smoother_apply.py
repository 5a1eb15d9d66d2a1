"""Application of the designed smoother as IIR filters, whole records or chunk by chunk.

See :mod:`forcestate.estimation.smoother` for the method.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import signal

from forcestate.errors import InputError
from forcestate.estimation.smoother_design import _ORDER, CHANNELS, SmootherGains
from forcestate.recording import check_signal

BLOCK_SIZE = 1 << 16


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
