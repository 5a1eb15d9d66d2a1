"""Application of the designed smoother as IIR filters, whole records or chunk by chunk.

See :mod:`forcestate.estimation.smoother` for the method.
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np

from forcestate.errors import InputError
from forcestate.estimation.smoother_design import _ORDER, SmootherGains
from forcestate.recording import check_signal

BLOCK_SIZE = 1 << 16


@numba.njit(cache=True, nogil=True)
def _block_recursion(e, start, size, b11, b12, b21, b22, out):
    """w_k = B w_{k-1} + e_k from rest for one 1x1 (b11) or 2x2 real modal block B.

    Rows ``start`` (and ``start + 1``) of ``e`` and ``out``; the coupled (real modal) form,
    run directly, compiled once and cached.
    """
    n = e.shape[1]
    if size == 1:
        w = 0.0
        for k in range(n):
            w = b11 * w + e[start, k]
            out[start, k] = w
        return
    w0 = 0.0
    w1 = 0.0
    for k in range(n):
        u0 = b11 * w0 + b12 * w1 + e[start, k]
        u1 = b21 * w0 + b22 * w1 + e[start + 1, k]
        out[start, k] = u0
        out[start + 1, k] = u1
        w0 = u0
        w1 = u1


def _run_block(start: int, block: np.ndarray, e: np.ndarray, out: np.ndarray):
    """One 1x1 or 2x2 modal block of the recursion, rows ``start``... of ``e`` into ``out``."""
    if block.shape[0] == 1:
        _block_recursion(e, start, 1, float(block[0, 0]), 0.0, 0.0, 0.0, out)
    else:
        (b11, b12), (b21, b22) = block
        _block_recursion(e, start, 2, float(b11), float(b12), float(b21), float(b22), out)


def _run_modal(specs, inputs: np.ndarray, state: np.ndarray, pool=None, out=None) -> np.ndarray:
    """w_k = B w_{k-1} + e_k for block-diagonal B, from w_{-1} = ``state``; inputs (n, N).

    ``inputs`` is modified in place (pass a fresh array).  With a thread ``pool`` the
    independent blocks run concurrently (the kernel releases the GIL).
    """
    e = np.ascontiguousarray(inputs, dtype=float)
    out = np.empty_like(e) if out is None else out
    for start, block in specs:
        rows = slice(start, start + block.shape[0])
        e[rows, 0] += block @ state[rows]
    if pool is None or len(specs) == 1 or e.shape[1] < 4096:
        for start, block in specs:
            _run_block(start, block, e, out)
        return out
    # two groups of blocks with about equal row counts, one per thread
    groups, rows = ([], []), [0, 0]
    for spec in sorted(specs, key=lambda item: -item[1].shape[0]):
        index = int(rows[1] < rows[0])
        groups[index].append(spec)
        rows[index] += spec[1].shape[0]

    def run(group):
        for start, block in group:
            _run_block(start, block, e, out)

    for future in [pool.submit(run, group) for group in groups if group]:
        future.result()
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


def _pool(workers: int):
    """A thread pool for the modal blocks, or a null context for one worker."""
    if int(workers) <= 1:
        return contextlib.nullcontext()
    return ThreadPoolExecutor(max_workers=2, thread_name_prefix="forcestate-smoother")


def _forward(
    gains: SmootherGains, y: np.ndarray, state: np.ndarray, pool=None, out=None
) -> np.ndarray:
    modal = gains._modal
    return _run_modal(modal["forward"], modal["forward_inputs"] @ y, state, pool, out)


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


def _backward(gains: SmootherGains, w: np.ndarray, state: np.ndarray | None, pool=None):
    """Smoothed SI states (n, N) of a chunk and the carried backward state."""
    modal = gains._modal
    if state is None:
        state = modal["terminal"] @ w[:, -1]
    # matmul on a reversed view takes numpy's slow strided loop: reverse by a copy instead
    inputs = modal["backward_inputs"] @ np.ascontiguousarray(w[:, ::-1])
    u = _run_modal(modal["backward"], inputs, state, pool)  # in reversed time
    return ((modal["scale"][:, None] * modal["w"]) @ u)[:, ::-1], u[:, -1]


def _result(gains: SmootherGains, states: np.ndarray) -> dict:
    return {
        "displacement": states[0],
        "velocity": states[1],
        "acceleration": states[2],
        "bias": states[3] if gains.bias_state else None,
    }


def smooth_chunks(
    gains: SmootherGains, chunks: Sequence, *, keep_forward: bool = False, workers: int = 1
):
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
    workers : int
        Threads for the independent modal blocks (1: none; 2 or more: two).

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
    with _pool(workers) as pool:
        yield from _smooth_chunks(gains, chunks, keep_forward, pool)


def _smooth_chunks(gains: SmootherGains, chunks: Sequence, keep_forward: bool, pool):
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
        w = _forward(gains, y, state, pool)
        state = w[:, -1].copy()  # a view would keep the chunk's forward states alive
        if keep_forward:
            kept.append(w)
    carried = None
    for index in reversed(range(len(chunks))):
        w = (
            kept.pop()
            if keep_forward
            else _forward(
                gains, _scaled_inputs(gains, chunks[index], offsets=offsets), boundary[index], pool
            )
        )
        states, carried = _backward(gains, w, carried, pool)
        yield index, _result(gains, np.ascontiguousarray(states))


def run_smoother(
    gains: SmootherGains,
    *,
    displacement=None,
    velocity=None,
    acceleration=None,
    block_size: int = BLOCK_SIZE,
    workers: int = 2,
) -> dict:
    """Apply the designed smoother to whole records.

    Parameters
    ----------
    gains : SmootherGains
        From :func:`smoother_gains` or :func:`design_smoother`.
    displacement, velocity, acceleration : ndarray, shape (n_samples,), optional
        Measured channels [m], [m/s], [m/s^2]; exactly those in ``gains.channels``.
    block_size : int
        Samples per internal block (cache use only; results agree to rounding).
    workers : int
        Threads for the independent modal blocks (1: none; 2 or more: two).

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
    if gains._modal.get("backward") is None:
        raise InputError("these gains were designed for filtering only")
    modal = gains._modal
    n_samples = arrays[gains.channels[0]].size
    for name, values in arrays.items():
        if values.size != n_samples:
            raise InputError(
                f"has {values.size} samples but {gains.channels[0]} has {n_samples}", channel=name
            )
    columns = [arrays[name] for name in gains.channels]
    means = np.zeros(len(columns))
    if gains.drift_frequency is not None:  # the means of velocity and acceleration
        means = np.array(
            [np.mean(c / s) for c, s in zip(columns, modal["input_scale"], strict=True)]
        )

    def scaled(block):  # the scaled inputs of one block (no copy of the whole record)
        y = np.empty((len(columns), len(range(n_samples)[block])))
        for i, column in enumerate(columns):
            np.divide(column[block], modal["input_scale"][i], out=y[i])
            y[i] -= means[i]
        return y

    block_size = max(int(block_size), 1)
    starts = range(0, n_samples, block_size)
    forward = np.empty((gains.n_states, n_samples))
    with _pool(workers) as pool:
        state = _warm_state(gains, scaled(slice(0, modal["warm"])))
        for s in starts:
            block = slice(s, s + block_size)
            state = _forward(gains, scaled(block), state, pool, out=forward[:, block])[:, -1]
        carried = None
        for s in reversed(starts):  # each block's smoothed states overwrite its forward ones
            block = slice(s, s + block_size)
            forward[:, block], carried = _backward(gains, forward[:, block], carried, pool)
    return _result(gains, forward)
