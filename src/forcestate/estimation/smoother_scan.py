"""First-order linear recursions w_k = lam w_{k-1} + d_k in numpy, without a compiled loop.

The smoother's modal matrices are block-diagonal with 1x1 and 2x2 blocks
(:func:`forcestate.estimation.smoother_design._real_modal`): each 1x1 block is a real
first-order recursion, each 2x2 block in coupled form [[a, b], [-b, a]] a complex one in
z = w_0 + i w_1 with lam = a - i b (any other 2x2 block after its eigendecomposition).
numpy has no recursion primitive (``scipy.signal.lfilter`` has one, but importing
scipy.signal imports scipy.linalg, ~0.4 s alone, more than the recursion at 1e6 samples);
so each recursion runs as a scan:

* a slow pole, blocked: the samples in blocks of L, inside a block the zero-start solution
  lam^j cumsum(lam^-j d) (L chosen so that |lam|^-L stays below ``BLOCK_GROWTH`` and the
  phase of lam^L below ``BLOCK_PHASE`` rad, so the powers neither overflow nor lose
  phase; the sequential partial sums then carry at most ~L ulp, measured below 1e-12 of
  the largest state against a plain loop and the numba kernels), the state entering each
  block by the same
  scan over the N / L block ends with the pole lam^L, then added as carry * lam^(j+1);
* a fast pole (|lam|^T below ``NEGLIGIBLE`` within T <= ``DOUBLING_SPAN`` samples), by
  recursive doubling: w[s:] += lam^s w[:-s] for s = 1, 2, 4, ... until lam^s is negligible
  (exact to rounding: what it leaves out is below 1e-17 of the terms kept); every factor
  has |lam^s| <= 1, so nothing grows.

These are pure numpy functions of arrays (no state, no numba).
"""

from __future__ import annotations

import cmath
import math
from typing import NamedTuple

import numpy as np

BLOCK_GROWTH = 1e3  # bound on |lam|^-L inside a block: the partial sums' growth
BLOCK_PHASE = 64.0  # bound on |arg lam| L [rad]: the powers' phase error ~ eps * this
MAX_BLOCK = 1 << 14  # bound on L (the powers' length) for poles nearer 1
NEGLIGIBLE = 1e-17  # a contribution times |lam|^s below this fraction is dropped
DOUBLING_SPAN = 64  # poles with |lam|^64 < NEGLIGIBLE run by doubling (6 passes at most)
PARALLEL_SAMPLES = 1 << 12  # shorter runs stay on the calling thread (dispatch ~20 us)
_MAX_DEPTH = 6  # levels of block-end plans (each level's L >= 2; |lam| = 1 never ends)


class ScanPlan(NamedTuple):
    """How :func:`first_order_scan` runs one pole (from :func:`scan_plan`).

    ``span``: samples of memory of a doubling scan (0 for lam = 0; None when blocked);
    ``length`` L, ``up`` lam^j and ``down`` lam^-j (j = 0 .. L-1) of a blocked scan, whose
    block ends run by the plan ``carry`` of lam^L.
    """

    pole: float | complex
    span: int | None
    length: int = 0
    up: np.ndarray | None = None
    down: np.ndarray | None = None
    carry: ScanPlan | None = None


def _powers(lam, exponents):
    """lam ** exponents, real for a real lam; |lam|^j exp(i j arg lam) for a complex one
    (the complex power of numpy goes through log and exp with the same rounding)."""
    if isinstance(lam, complex):
        return abs(lam) ** exponents * np.exp(1j * cmath.phase(lam) * exponents)
    return lam**exponents


def _up_down(lam, length: int) -> tuple:
    """lam^j and lam^-j for j = 0 .. length - 1 (lam != 0).

    As exp(+-j log|lam|) (numpy's exp is vectorised, its power a libm call per element,
    ~20 times slower): the exponent's rounding is j |log lam| eps <= log(BLOCK_GROWTH) eps,
    so each power carries a few ulp.  The sign of a negative lam alternates; the phase
    factors of a complex lam come from one exp, lam^-j's being their conjugate (cos is
    even and sin odd).
    """
    exponents = np.arange(length, dtype=float)
    rate = math.log(abs(lam))
    up, down = np.exp(rate * exponents), np.exp(-rate * exponents)
    if isinstance(lam, complex):
        phase = np.exp(1j * cmath.phase(lam) * exponents)
        return up * phase, down * phase.conj()
    if lam < 0.0:
        up[1::2] *= -1.0
        down[1::2] *= -1.0
    return up, down


def _doubling_span(magnitude: float) -> int:
    """Samples after which |lam|^s < NEGLIGIBLE (0 for lam = 0)."""
    if magnitude == 0.0:
        return 0
    return math.ceil(math.log(NEGLIGIBLE) / math.log(magnitude))


def scan_plan(lam, depth: int = 0, limit: int | None = None) -> ScanPlan:
    """The plan of the pole ``lam`` (float or complex, per sample) for :func:`first_order_scan`:
    doubling for a fast pole, blocks of L samples otherwise, their ends by the plan of lam^L
    (``depth`` levels of it at most: |lam^L| <= 1e-3 for a pole not capped by ``MAX_BLOCK``,
    so one or two levels end in doubling).  ``limit``: the longest run the plan will scan;
    L is capped to it (a short run computes only the powers it uses, in one block)."""
    lam = complex(lam) if isinstance(lam, complex) else float(lam)
    magnitude = abs(lam)
    if magnitude < 1.0:
        span = _doubling_span(magnitude)
        if span <= DOUBLING_SPAN:
            return ScanPlan(lam, span)
    rate = abs(math.log(magnitude)) if magnitude > 0.0 else math.inf
    phase = abs(cmath.phase(lam)) if isinstance(lam, complex) else 0.0
    length = min(
        MAX_BLOCK, math.log(BLOCK_GROWTH) / max(rate, 1e-300), BLOCK_PHASE / max(phase, 1e-300)
    )
    length = max(int(min(length, limit or length)), 2)
    carry = None
    if depth < _MAX_DEPTH:
        carry_limit = None if limit is None else limit // length + 1
        carry = scan_plan(_powers(lam, float(length)), depth + 1, carry_limit)
    return ScanPlan(lam, None, length, *_up_down(lam, length), carry)


def _loop(lam, drive: np.ndarray, start) -> np.ndarray:
    """w_k = lam w_{k-1} + d_k one sample at a time (for the few block ends of a pole on
    the unit circle past ``_MAX_DEPTH`` levels)."""
    out = np.empty_like(drive)
    for k, value in enumerate(drive):
        start = lam * start + value
        out[k] = start
    return out


def _doubling(plan: ScanPlan, values: np.ndarray) -> np.ndarray:
    """Scan ``values`` (the inputs, the start folded into the first) in place by doubling."""
    size = values.size
    shift, factor = 1, plan.pole
    term = np.empty_like(values)
    while shift < size:
        np.multiply(values[:-shift], factor, out=term[: size - shift])
        values[shift:] += term[: size - shift]
        if 2 * shift >= plan.span:  # every output now holds the terms up to lam^(2 shift - 1)
            break
        shift, factor = 2 * shift, factor * factor
    return values


def _block(plan: ScanPlan, drive: np.ndarray, start, out: np.ndarray) -> None:
    """One block shorter than L: lam^j (cumsum(lam^-j d) + lam start) into ``out``."""
    size = drive.size
    np.multiply(drive, plan.down[:size], out=out)
    np.cumsum(out, out=out)
    out += plan.pole * start
    out *= plan.up[:size]


def _blocked(plan: ScanPlan, drive: np.ndarray, start, out: np.ndarray) -> None:
    """The blocked scan of ``drive`` from ``start`` into ``out`` (see the module), in place
    in ``out`` (a 1-D array, so its blocks are a (blocks, L) view at any stride)."""
    size, length = drive.size, plan.length
    full = size // length * length
    if full:
        blocks = full // length
        view = out[:full].reshape(blocks, length)
        # lam^-j times the zero-start solution, block by block
        np.multiply(drive[:full].reshape(blocks, length), plan.down, out=view)
        np.cumsum(view, axis=1, out=view)
        entering = np.empty(blocks, dtype=view.dtype)  # the state before each block
        entering[0] = start
        if blocks > 1:
            ends = view[:-1, -1] * plan.up[-1]
            if plan.carry is None:  # a pole on the unit circle: the block ends one by one
                entering[1:] = _loop(plan.up[-1] * plan.pole, ends, entering[0])
            else:
                entering[1:] = first_order_scan(plan.carry, ends, start)
        entering *= plan.pole
        view += entering[:, None]
        view *= plan.up
        start = out[full - 1]
    if full < size:
        _block(plan, drive[full:], start, out[full:])


def first_order_scan(lam, drive: np.ndarray, start=0.0, out=None) -> np.ndarray:
    """w_k = lam w_{k-1} + d_k for k = 0 .. N-1 from w_{-1} = ``start``.

    Parameters
    ----------
    lam : float, complex or ScanPlan
        The pole (dimensionless, per sample; |lam| <= 1 keeps the recursion stable), or its
        :func:`scan_plan` (to reuse the powers over many calls).
    drive : ndarray, shape (N,)
        The inputs d_k, real or complex (same units as w).
    start : float or complex
        The state before the first sample.
    out : ndarray, shape (N,), optional
        Receives the states (may be ``drive``); of the result's dtype.

    Returns
    -------
    ndarray, shape (N,)
        The states w_k, complex when the pole, ``drive`` or ``start`` is.
    """
    plan = lam if isinstance(lam, ScanPlan) else scan_plan(lam)
    drive = np.asarray(drive)
    complex_ = isinstance(plan.pole, complex) or np.iscomplexobj(drive)
    complex_ = complex_ or isinstance(start, complex)
    dtype = complex if complex_ else float
    start = dtype(start)
    if out is None:
        out = np.empty(drive.size, dtype=dtype)
    if drive.size == 0:
        return out
    if plan.span is not None:
        if out is not drive:
            out[...] = drive
        out[0] += plan.pole * start
        if plan.span > 1:
            _doubling(plan, out)
        return out
    _blocked(plan, drive, start, out)
    return out


def block_poles(specs, limit: int | None = None) -> tuple:
    """The scalar recursions of a block-diagonal modal matrix, planned.

    Parameters
    ----------
    specs : sequence of (int, ndarray)
        (first state index, block) pairs, each block (1, 1) or (2, 2).
    limit : int, optional
        The longest run (samples) the plans will scan (see :func:`scan_plan`).

    Returns
    -------
    tuple of (int, int, tuple of ScanPlan, ndarray or None)
        (start, size, plans, basis): a 1x1 block's real pole; a coupled 2x2 block
        [[a, b], [-b, a]]'s complex pole a - i b in z = w_0 + i w_1 (basis None); any other
        2x2 block its two eigenvalues and eigenvector basis V (w = Re V z).
    """
    poles = []
    for start, block in specs:
        block = np.asarray(block, dtype=float)
        if block.shape == (1, 1):
            poles.append((start, 1, (scan_plan(float(block[0, 0]), limit=limit),), None))
        elif block[0, 0] == block[1, 1] and block[0, 1] == -block[1, 0]:
            pole = complex(block[0, 0], -block[0, 1])
            poles.append((start, 2, (scan_plan(pole, limit=limit),), None))
        else:
            values, basis = np.linalg.eig(block)
            plans = tuple(scan_plan(complex(value), limit=limit) for value in values)
            poles.append((start, 2, plans, basis.astype(complex)))
    return tuple(poles)


def _scan_block(block, drive: np.ndarray, state: np.ndarray, out: np.ndarray) -> None:
    """One (start, size, plans, basis) entry of :func:`block_poles` over its rows."""
    start, size, plans, basis = block
    if size == 1:
        row = out[start]
        first_order_scan(plans[0], row if out is drive else drive[start], state[start], out=row)
    elif basis is None:
        z = np.empty(drive.shape[1], dtype=complex)
        z.real, z.imag = drive[start], drive[start + 1]
        first_order_scan(plans[0], z, complex(state[start], state[start + 1]), out=z)
        out[start], out[start + 1] = z.real, z.imag
    else:
        rows = slice(start, start + size)
        inverse = np.linalg.inv(basis)
        z0, z1 = inverse @ drive[rows], inverse @ state[rows]
        z = np.stack([first_order_scan(p, d, s) for p, d, s in zip(plans, z0, z1, strict=True)])
        out[rows] = (basis @ z).real


def modal_scan(
    poles, drive: np.ndarray, state: np.ndarray, out: np.ndarray, pool=None
) -> np.ndarray:
    """w_k = B w_{k-1} + e_k for the block-diagonal B of ``poles`` (:func:`block_poles`).

    Parameters
    ----------
    poles : tuple
        From :func:`block_poles`.
    drive : ndarray, shape (n, N)
        The inputs e_k in modal coordinates.
    state : ndarray, shape (n,)
        w_{-1}.
    out : ndarray, shape (n, N)
        Receives the states w_k (may be ``drive`` itself).
    pool : concurrent.futures.Executor, optional
        Runs the blocks (independent recursions on their own rows) concurrently: numpy
        releases the GIL in its loops.  The result is the same bit for bit.

    Returns
    -------
    ndarray, shape (n,)
        The last state w_{N-1} (``state`` when N = 0).
    """
    size_n = drive.shape[1]
    if pool is None or len(poles) < 2 or size_n < PARALLEL_SAMPLES:
        for block in poles:
            _scan_block(block, drive, state, out)
    else:
        jobs = [pool.submit(_scan_block, block, drive, state, out) for block in poles]
        for job in jobs:
            job.result()
    return out[:, -1].copy() if size_n else np.array(state, dtype=float)


def small_product(
    matrix: np.ndarray, values: np.ndarray, out: np.ndarray | None = None, pool=None
) -> np.ndarray:
    """matrix @ values for a small matrix (r, k <= 4) and long values (k, N).

    By ``numpy.einsum`` rather than ``matmul``: matmul calls BLAS, whose worker threads
    wake for each call (slow on a busy machine unless the caller limited BLAS to one
    thread), and einsum's loop is faster on these shapes anyway (0.56 ms against 0.86 ms
    for 4 x 4 @ 4 x 65536 on one thread).  ``pool`` (an Executor): the two halves of the
    columns concurrently (each column's sum is the same, bit for bit).
    """
    size_n = values.shape[1]
    if pool is None or size_n < PARALLEL_SAMPLES:
        return np.einsum("ij,jk->ik", matrix, values, out=out)
    if out is None:
        out = np.empty((matrix.shape[0], size_n), dtype=np.result_type(matrix, values))
    half = size_n // 2
    parts = (slice(0, half), slice(half, size_n))
    jobs = [pool.submit(np.einsum, "ij,jk->ik", matrix, values[:, s], out=out[:, s]) for s in parts]
    for job in jobs:
        job.result()
    return out
