"""Application of the designed smoother as IIR filters, whole records or chunk by chunk.

See :mod:`forcestate.estimation.smoother` for the method.  The recursions run as numpy
scans (:mod:`forcestate.estimation.smoother_scan`); numba (the kernels of
:mod:`forcestate.estimation.smoother_numba`) is imported only for records of
``NUMBA_SAMPLES`` samples or more.
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence

import numpy as np

from forcestate.errors import InputError
from forcestate.estimation.smoother_design import _ORDER, SmootherGains
from forcestate.estimation.smoother_scan import block_poles, modal_scan, small_product
from forcestate.recording import check_signal

BLOCK_SIZE = 1 << 16
SCAN_SEGMENT = 1 << 16  # samples per numpy scan (fixed: the result does not depend on block_size)
# Records of at least this many samples run the numba kernels (smoother_numba), shorter ones
# the numpy scans (smoother_scan).  Measured on the 2-core VM (shared, load 2-8), CPU s of
# run_smoother on a displacement + acceleration record (4 states): numpy 0.12-0.15 at 1e6
# and 2.1-2.9 at 1e7; numba 0.03-0.05 at 1e6 and 0.4-1.7 at 1e7 once loaded, but loading
# costs ~1 CPU s once per process (import numba ~0.5 s, first dispatch of the cached kernels
# 0.4-0.6 s).  Fresh process, numpy against numba: 2.1-2.4 / 2.3-3.0 at 1e7, 2.2-2.8 /
# 2.5-2.9 at 1.4e7, 2.6-3.3 / 2.7-3.5 at 1.7e7 (break-even), 5.1 / 2.8-3.9 at 2e7.
NUMBA_SAMPLES = 20_000_000
# Workers of run_smoother's numpy passes: with 2, the modes' scans and the products' column
# halves run on two threads (numpy releases the GIL in its loops; the same bits).  On the
# shared 2-core VM (load 4-6) that cost CPU and gained no wall: 1e6 0.19-0.24 CPU s against
# 0.17-0.28 on one thread, 1e7 2.9-3.2 CPU s / 4.3 s wall against 2.2-2.5 / 3.0-3.7.  So one
# thread by default; 2 may pay on an idle multi-core machine.
THREADS = 1
THREAD_SAMPLES = 1 << 18  # records shorter than this run on the calling thread


def _run_modal(specs, inputs: np.ndarray, state: np.ndarray) -> np.ndarray:
    """w_k = B w_{k-1} + e_k for the block-diagonal B of ``specs``, from w_{-1} = ``state``.

    ``inputs`` e, shape (n, N), in modal coordinates (numpy scans,
    :mod:`forcestate.estimation.smoother_scan`), for the jerk search's runs over a segment's
    ends (:mod:`forcestate.estimation.smoother_gcv`).
    """
    e = np.asarray(inputs, dtype=float)
    out = np.empty_like(e)
    modal_scan(block_poles(specs, limit=e.shape[1]), e, np.asarray(state, dtype=float), out)
    return out


def _uses_numba(n_samples: int) -> bool:
    """Whether a record of ``n_samples`` runs the numba kernels (see ``NUMBA_SAMPLES``)."""
    return n_samples >= NUMBA_SAMPLES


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
    modal = gains._modal
    y = np.asarray(y, dtype=float)
    limit = min(SCAN_SEGMENT, y.shape[1])
    poles, state = block_poles(modal["forward"], limit), np.asarray(state, dtype=float)
    for lo in range(0, y.shape[1], SCAN_SEGMENT):
        hi = min(lo + SCAN_SEGMENT, y.shape[1])
        drive = small_product(modal["forward_inputs"], y[:, lo:hi])
        state = modal_scan(poles, drive, state, out[:, lo:hi])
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


def _backward(gains: SmootherGains, w: np.ndarray, state: np.ndarray | None, pool=None):
    """Smoothed SI states (n, N) of a chunk, written over its forward states ``w``, and the
    carried backward state (``state`` None: the RTS terminal condition at the chunk's end).

    Segment by segment of ``SCAN_SEGMENT`` samples from the end: u_k = B u_{k+1} + J w_k
    in reversed time, then w_k = C u_k; ``pool`` (an Executor) runs the modes and the
    products' column halves concurrently (the same result bit for bit).
    """
    modal = gains._modal
    if state is None:
        state = modal["terminal"] @ w[:, -1]
    state = np.asarray(state, dtype=float)
    output = modal["scale"][:, None] * modal["w"]
    limit = min(SCAN_SEGMENT, w.shape[1])
    inputs, poles = modal["backward_inputs"], block_poles(modal["backward"], limit)
    for hi in range(w.shape[1], 0, -SCAN_SEGMENT):
        lo = max(hi - SCAN_SEGMENT, 0)
        drive = small_product(inputs, w[:, lo:hi], pool=pool)
        reverse = drive[:, ::-1]  # the scan runs over reversed views, no copies
        state = modal_scan(poles, reverse, state, reverse, pool)
        small_product(output, drive, out=w[:, lo:hi], pool=pool)
    return w, state


def _result(gains: SmootherGains, states: np.ndarray) -> dict:
    return {
        "displacement": states[0],
        "velocity": states[1],
        "acceleration": states[2],
        "bias": states[3] if gains.bias_state else None,
    }


def smooth_chunks(
    gains: SmootherGains,
    chunks: Sequence,
    *,
    keep_forward: bool = False,
    record_samples: int | None = None,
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
    record_samples : int, optional
        The record's length: from ``NUMBA_SAMPLES`` samples on, every chunk runs the numba
        kernels, as :func:`run_smoother` does on such a record (states equal to the numpy
        scans' within rounding, 1e-12 of max |state|); None or fewer: the numpy scans.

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
    kernels = _chunk_kernels(gains, record_samples)
    yield from _smooth_chunks(gains, chunks, keep_forward, kernels)


class _NumpyChunks:
    """Forward and backward recursions of one chunk by the numpy scans."""

    def __init__(self, gains: SmootherGains):
        self.gains = gains

    def forward(self, y: np.ndarray, state: np.ndarray) -> np.ndarray:
        return _forward(self.gains, y, state)

    def backward(self, w: np.ndarray, state: np.ndarray | None):
        return _backward(self.gains, w, state)


class _NumbaChunks:
    """The same recursions of one chunk by the numba kernels (``_numba_pass``'s operands)."""

    def __init__(self, gains: SmootherGains):
        from forcestate.estimation import smoother_numba  # numba only on this path

        modal, n = gains._modal, gains.n_states
        self.gains, self.kernels, self.n = gains, smoother_numba, n
        self.forward_operands = smoother_numba.operands(
            modal["forward_inputs"], modal["forward"], n
        )
        self.backward_operands = smoother_numba.operands(
            modal["backward_inputs"], modal["backward"], n
        )
        self.output = smoother_numba._padded(modal["scale"][:, None] * modal["w"])

    def forward(self, y: np.ndarray, state: np.ndarray) -> np.ndarray:
        out = np.empty((self.n, y.shape[1]))
        y = np.ascontiguousarray(y, dtype=float)
        state4 = self.kernels.state4(state, self.n)
        self.kernels._forward_kernel(y, *self.forward_operands, state4, out, 0)
        return out

    def backward(self, w: np.ndarray, state: np.ndarray | None):
        if state is None:  # the RTS terminal condition at the record's end
            state = self.gains._modal["terminal"] @ w[:, -1]
        state4 = self.kernels.state4(state, self.n)
        inputs, blocks = self.backward_operands
        first = self.kernels._backward_kernel(w, inputs, blocks, self.output, state4)
        return w, first[: self.n]


def _chunk_kernels(gains: SmootherGains, record_samples: int | None):
    """The recursions a streamed record of ``record_samples`` samples runs on."""
    if record_samples is not None and _uses_numba(int(record_samples)):
        return _NumbaChunks(gains)
    return _NumpyChunks(gains)


def _smooth_chunks(gains: SmootherGains, chunks: Sequence, keep_forward: bool, kernels):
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
        w = kernels.forward(y, state)
        state = w[:, -1].copy()  # a view would keep the chunk's forward states alive
        if keep_forward:
            kept.append(w)
    carried = None
    for index in reversed(range(len(chunks))):
        w = (
            kept.pop()
            if keep_forward
            else kernels.forward(
                _scaled_inputs(gains, chunks[index], offsets=offsets), boundary[index]
            )
        )
        states, carried = kernels.backward(w, carried)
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

    The forward pass runs segment by segment (the scaled inputs of one segment at a time)
    into one (n_states, n_samples) array; the backward pass then overwrites it in place
    with the smoothed states, in one reverse sweep: the record's only full-length array.
    The recursions are numpy scans on segments of ``SCAN_SEGMENT`` samples (on ``THREADS``
    threads for records of ``THREAD_SAMPLES`` or more), or the numba kernels on blocks of
    ``block_size`` for records of ``NUMBA_SAMPLES`` samples or more.

    Parameters
    ----------
    gains : SmootherGains
        From :func:`smoother_gains` or :func:`design_smoother`.
    displacement, velocity, acceleration : ndarray, shape (n_samples,), optional
        Measured channels [m], [m/s], [m/s^2]; exactly those in ``gains.channels``.
    block_size : int
        Samples per block of scaled inputs of the numba kernels (cache use only; the result
        does not depend on it).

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
    if _uses_numba(n_samples):
        _numba_pass(gains, scaled, buffer, starts, block_size, state, states)
        return _result(gains, states)
    poles = block_poles(modal["forward"], min(SCAN_SEGMENT, n_samples))
    buffer = np.empty(len(columns) * min(SCAN_SEGMENT, n_samples))
    with _threads(n_samples) as pool:
        for lo in range(0, n_samples, SCAN_SEGMENT):  # fixed segments: block_size changes nothing
            hi = min(lo + SCAN_SEGMENT, n_samples)
            drive = small_product(modal["forward_inputs"], scaled(lo, hi, buffer), pool=pool)
            state = modal_scan(poles, drive, state, states[:, lo:hi], pool)
        _backward(gains, states, None, pool)
    return _result(gains, states)


def _threads(n_samples: int):
    """A pool of ``THREADS`` workers for a record of ``THREAD_SAMPLES`` samples or more
    (the numpy loops release the GIL), else a context yielding None (the calling thread)."""
    if THREADS < 2 or n_samples < THREAD_SAMPLES:
        return contextlib.nullcontext()
    from concurrent.futures import ThreadPoolExecutor  # only when threads run

    return ThreadPoolExecutor(max_workers=THREADS)


def _numba_pass(gains: SmootherGains, scaled, buffer, starts, block_size, state, states):
    """Forward and backward passes of :func:`run_smoother` by the numba kernels."""
    from forcestate.estimation import smoother_numba as kernels  # numba only on this path

    modal, n = gains._modal, gains.n_states
    n_samples = states.shape[1]
    operands = kernels.operands(modal["forward_inputs"], modal["forward"], n)
    state = kernels.state4(state, n)
    for lo in starts:
        hi = min(lo + block_size, n_samples)
        state = kernels._forward_kernel(scaled(lo, hi, buffer), *operands, state, states, lo)
    output = kernels._padded(modal["scale"][:, None] * modal["w"])
    inputs, blocks = kernels.operands(modal["backward_inputs"], modal["backward"], n)
    terminal = kernels.state4(modal["terminal"] @ states[:, -1], n)
    kernels._backward_kernel(states, inputs, blocks, output, terminal)
