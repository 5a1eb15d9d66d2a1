"""Application of the designed smoother as IIR filters, whole records or chunk by chunk.

See :mod:`forcestate.estimation.smoother` for the method.
"""

from __future__ import annotations

from collections.abc import Sequence

import numba
import numpy as np

from forcestate.errors import InputError
from forcestate.estimation.smoother_design import _ORDER, SmootherGains
from forcestate.recording import check_signal

BLOCK_SIZE = 1 << 16


def _dense_blocks(specs, n: int) -> np.ndarray:
    """The block-diagonal B as a dense (4, 4) matrix (zero-padded past ``n`` states)."""
    matrix = np.zeros((4, 4))
    for start, block in specs:
        size = block.shape[0]
        matrix[start : start + size, start : start + size] = block
    return matrix


def _padded(matrix: np.ndarray, rows: int = 4, columns: int = 4) -> np.ndarray:
    out = np.zeros((rows, columns))
    out[: matrix.shape[0], : matrix.shape[1]] = matrix
    return out


@numba.njit(cache=True, nogil=True, inline="always")
def _step(b, w0, w1, w2, w3, d0, d1, d2, d3):  # pragma: no cover
    """B w + d for a block-diagonal 4 x 4 B of 1x1 and 2x2 blocks, summed in pairs:
    (b_i0 w0 + b_i1 w1) + (b_i2 w2 + b_i3 w3), which with the zeros of B is exactly each
    block's own b_ii w_i + b_ij w_j, on a chain two additions deep."""
    return (
        ((b[0, 0] * w0 + b[0, 1] * w1) + (b[0, 2] * w2 + b[0, 3] * w3)) + d0,
        ((b[1, 0] * w0 + b[1, 1] * w1) + (b[1, 2] * w2 + b[1, 3] * w3)) + d1,
        ((b[2, 0] * w0 + b[2, 1] * w1) + (b[2, 2] * w2 + b[2, 3] * w3)) + d2,
        ((b[3, 0] * w0 + b[3, 1] * w1) + (b[3, 2] * w2 + b[3, 3] * w3)) + d3,
    )


@numba.njit(cache=True, nogil=True)
def _forward_kernel(y, inputs, blocks, state, out, offset):  # pragma: no cover
    """w_k = B w_{k-1} + K y_k from w_{-1} = ``state`` into ``out[:, offset + k]``; the last w.

    ``y`` (m, length) scaled measurements, ``inputs`` K (4, m) and ``blocks`` B (4, 4)
    zero-padded past the ``out.shape[0]`` states: every modal block advances in the same
    loop (their chains overlap), the input product fused into it (no array of inputs).
    """
    m, length = y.shape
    n = out.shape[0]
    w0, w1, w2, w3 = state[0], state[1], state[2], state[3]
    for k in range(length):
        d0 = d1 = d2 = d3 = 0.0
        for j in range(m):
            value = y[j, k]
            d0 += inputs[0, j] * value
            d1 += inputs[1, j] * value
            d2 += inputs[2, j] * value
            d3 += inputs[3, j] * value
        w0, w1, w2, w3 = _step(blocks, w0, w1, w2, w3, d0, d1, d2, d3)
        out[0, offset + k] = w0
        out[1, offset + k] = w1
        out[2, offset + k] = w2
        if n == 4:
            out[3, offset + k] = w3
    return np.array([w0, w1, w2, w3])


@numba.njit(cache=True, nogil=True)
def _backward_kernel(w, inputs, blocks, output, state):  # pragma: no cover
    """The backward recursion over ``w`` (n, N) in reverse time, overwriting it in place.

    At each k from N - 1 down to 0: u = B u + J w[:, k] (from u = ``state``), then
    w[:, k] = C u; J = ``inputs``, B = ``blocks``, C = ``output``, each (4, 4) zero-padded
    past the n states.  Returns the last u (the state at sample 0), shape (4,).
    """
    n, length = w.shape
    u0, u1, u2, u3 = state[0], state[1], state[2], state[3]
    for k in range(length - 1, -1, -1):
        x0, x1, x2 = w[0, k], w[1, k], w[2, k]
        x3 = w[3, k] if n == 4 else 0.0
        d0 = inputs[0, 0] * x0 + inputs[0, 1] * x1 + inputs[0, 2] * x2 + inputs[0, 3] * x3
        d1 = inputs[1, 0] * x0 + inputs[1, 1] * x1 + inputs[1, 2] * x2 + inputs[1, 3] * x3
        d2 = inputs[2, 0] * x0 + inputs[2, 1] * x1 + inputs[2, 2] * x2 + inputs[2, 3] * x3
        d3 = inputs[3, 0] * x0 + inputs[3, 1] * x1 + inputs[3, 2] * x2 + inputs[3, 3] * x3
        u0, u1, u2, u3 = _step(blocks, u0, u1, u2, u3, d0, d1, d2, d3)
        w[0, k] = output[0, 0] * u0 + output[0, 1] * u1 + output[0, 2] * u2 + output[0, 3] * u3
        w[1, k] = output[1, 0] * u0 + output[1, 1] * u1 + output[1, 2] * u2 + output[1, 3] * u3
        w[2, k] = output[2, 0] * u0 + output[2, 1] * u1 + output[2, 2] * u2 + output[2, 3] * u3
        if n == 4:
            w[3, k] = output[3, 0] * u0 + output[3, 1] * u1 + output[3, 2] * u2 + output[3, 3] * u3
    return np.array([u0, u1, u2, u3])


def _operands(gains: SmootherGains, direction: str) -> tuple:
    """(inputs, B) of the forward or backward kernel, zero-padded to 4 states."""
    modal = gains._modal
    inputs = modal[f"{direction}_inputs"]
    return _padded(inputs, 4, inputs.shape[1]), _dense_blocks(modal[direction], gains.n_states)


def _state4(state, n: int) -> np.ndarray:
    """A modal state of n entries zero-padded to the kernels' 4."""
    out = np.zeros(4)
    out[:n] = np.asarray(state, dtype=float)[:n]
    return out


def _run_modal(specs, inputs: np.ndarray, state: np.ndarray) -> np.ndarray:
    """w_k = B w_{k-1} + e_k for the block-diagonal B of ``specs``, from w_{-1} = ``state``.

    ``inputs`` e, shape (n, N), in modal coordinates; the forward kernel with an identity
    input matrix (its products with the zeros and ones are exact), for the jerk search's
    runs over a segment's ends (:mod:`forcestate.estimation.smoother_gcv`).
    """
    e = np.ascontiguousarray(inputs, dtype=float)
    n = e.shape[0]
    out = np.empty_like(e)
    identity = _padded(np.eye(n), 4, n)
    _forward_kernel(e, identity, _dense_blocks(specs, n), _state4(state, n), out, 0)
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
    out = np.empty((len(columns), length))  # (column / scale) - offset, in one array
    for i, column in enumerate(columns):
        np.divide(column, gains._modal["input_scale"][i], out=out[i])
        if offsets.size:
            out[i] -= offsets[i]
    return out


def _forward(gains: SmootherGains, y: np.ndarray, state: np.ndarray, out=None) -> np.ndarray:
    """Forward modal states (n, N) of the scaled inputs ``y`` (m, N) from w_{-1} = ``state``."""
    out = np.empty((gains.n_states, y.shape[1])) if out is None else out
    y = np.ascontiguousarray(y, dtype=float)
    _forward_kernel(y, *_operands(gains, "forward"), _state4(state, gains.n_states), out, 0)
    return out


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
    """Smoothed SI states (n, N) of a chunk, written over its forward states ``w``, and the
    carried backward state (``state`` None: the RTS terminal condition at the chunk's end)."""
    modal = gains._modal
    if state is None:
        state = modal["terminal"] @ w[:, -1]
    n = gains.n_states
    output = _padded(modal["scale"][:, None] * modal["w"])
    inputs, blocks = _operands(gains, "backward")
    carried = _backward_kernel(w, inputs, blocks, output, _state4(state, n))
    return w, carried[:n]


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
    yield from _smooth_chunks(gains, chunks, keep_forward)


def _smooth_chunks(gains: SmootherGains, chunks: Sequence, keep_forward: bool):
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
        state = w[:, -1].copy()  # a view would keep the chunk's forward states alive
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


def _checked_channels(gains: SmootherGains, given: dict) -> list:
    """The measured channels in ``gains.channels`` order, finite, 1-D and of one length."""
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
    if gains._modal.get("backward") is None:
        raise InputError("these gains were designed for filtering only")
    n_samples = arrays[gains.channels[0]].size
    for name, values in arrays.items():
        if values.size != n_samples:
            raise InputError(
                f"has {values.size} samples but {gains.channels[0]} has {n_samples}", channel=name
            )
    return [arrays[name] for name in gains.channels]


def run_smoother(
    gains: SmootherGains,
    *,
    displacement=None,
    velocity=None,
    acceleration=None,
    block_size: int = BLOCK_SIZE,
) -> dict:
    """Apply the designed smoother to whole records.

    The forward pass runs block by block (the scaled inputs of one block at a time) into
    one (n_states, n_samples) array; the backward pass then overwrites it in place with the
    smoothed states, in one reverse sweep: the record's only full-length array.

    Parameters
    ----------
    gains : SmootherGains
        From :func:`smoother_gains` or :func:`design_smoother`.
    displacement, velocity, acceleration : ndarray, shape (n_samples,), optional
        Measured channels [m], [m/s], [m/s^2]; exactly those in ``gains.channels``.
    block_size : int
        Samples per block of scaled inputs (cache use only; the result does not depend on it).

    Returns
    -------
    dict
        ``displacement`` [m], ``velocity`` [m/s], ``acceleration`` [m/s^2] and ``bias``
        [m/s^2] (None without the bias state), each shape (n_samples,): rows of one array.
    """
    given = {"displacement": displacement, "velocity": velocity, "acceleration": acceleration}
    columns = _checked_channels(gains, given)
    modal = gains._modal
    n_samples = columns[0].size
    block_size = max(int(block_size), 1)
    starts = range(0, n_samples, block_size)
    means = np.zeros(len(columns))
    if gains.drift_frequency is not None:  # the means of velocity and acceleration
        for i, (column, scale) in enumerate(zip(columns, modal["input_scale"], strict=True)):
            means[i] = sum(float(np.sum(column[s : s + block_size] / scale)) for s in starts)
        means /= n_samples
    buffer = np.empty(len(columns) * min(block_size, n_samples))

    def scaled(lo, hi, out):  # the scaled inputs of samples lo:hi, C-ordered in ``out``
        y = out[: len(columns) * (hi - lo)].reshape(len(columns), hi - lo)
        for i, column in enumerate(columns):
            np.divide(column[lo:hi], modal["input_scale"][i], out=y[i])
            y[i] -= means[i]
        return y

    warm = min(modal["warm"], n_samples)
    state = _warm_state(gains, scaled(0, warm, np.empty(len(columns) * warm)))
    states = np.empty((gains.n_states, n_samples))
    operands = _operands(gains, "forward")
    state = _state4(state, gains.n_states)
    for lo in starts:
        hi = min(lo + block_size, n_samples)
        state = _forward_kernel(scaled(lo, hi, buffer), *operands, state, states, lo)
    _backward(gains, states, None)
    return _result(gains, states)
