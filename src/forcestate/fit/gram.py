"""The linear fit from mergeable per-chunk statistics: no design of the whole record.

A fit of fixed terms on samples, F_T ~ X c, needs of the design X (n_used x p) only its
column-scaled Gram matrix, X^T y, y^T y and, for the batch-means uncertainty, the score
sums S_b = sum_{t in b} X_t r_t of the batches of :func:`~forcestate.fit.uncertainty.
batch_bounds`.  :func:`fit_in_chunks` builds X chunk by chunk (``CHUNK`` samples, from a
callable) and makes one pass:

0. a pilot fit c0 (column-scaled ``lstsq``) on eight 8192-sample spans spread over the
   record (the whole record when it is shorter), and the mean m0 of their y;
1. per batch b, the Gram matrix G_b of [X | r0 | y - m0 | a] over its used rows, with
   r0 = y - X c0 (a: the estimated acceleration, for the mass sensitivity -pinv(X) a of a
   fixed mass), the used rows of a chunk gathered and multiplied by BLAS (X_b^T X_b).

The solve gives the correction d = c - c0 from G = sum_b G_b and X^T r0; then
r^T r = r0^T r0 - 2 d^T X^T r0 + d^T X^T X d and S_b = X_b^T r0 - X_b^T X_b d.  Because r0
is already the residual of a near solution, neither cancels as the raw sums would (X^T y
and X^T X c agree to many digits when the fit is good); the target's sums are about m0.

Solve: with the columns scaled to unit RMS (as :func:`~forcestate.fit.linear.fit_linear`
does), the scaled Gram G = D^-1 X^T X D^-1 has eigenvalues s_i^2, the squared singular
values of the scaled design; d = D^-1 V diag(1/s^2) V^T D^-1 X^T r0 over those with
s_i > eps max(n, p) s_max (numpy's ``lstsq`` rule).  The rank reported is that of every
engine (:func:`~forcestate.fit.linear.numerical_rank`: s_i above 10 sqrt(eps) s_max, what
Gram-derived singular values resolve), so it does not depend on the chunking.  The normal
equations lose accuracy as the square of the condition number, so when the scaled design's
condition exceeds ``GRAM_CONDITION`` (1e4, where the fit already warns) a second pass
solves by TSQR: the R factor of [X | y | a] merged chunk by chunk (QR of the stacked
triangles), solved like ``lstsq`` on the small triangle; the result then agrees with a
``lstsq`` of the whole design to rounding whatever the conditioning.

Memory: a few chunks of p columns, whatever the record's length; time: the p-column
design is built once (twice with TSQR), in cache-sized pieces.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from forcestate.errors import InputError
from forcestate.fit.linear import FitStatistics, condition_of, numerical_rank
from forcestate.fit.uncertainty import (
    N_BATCHES,
    Uncertainty,
    batch_bounds,
    batch_means_from_sums,
)

CHUNK = 1 << 16  # samples per chunk of the design
PILOT_SPANS, PILOT_SIZE = 8, 1 << 13  # spans of the pilot fit the pass expands about
GRAM_CONDITION = 1.0e4  # above this condition of the scaled design the solve uses TSQR


@dataclass(frozen=True)
class ChunkedFit:
    """A linear fit made from per-chunk statistics.

    Attributes
    ----------
    names : tuple of str
        Column names.
    coefficients : ndarray, shape (n_terms,)
        Fitted coefficients (SI).
    statistics : FitStatistics
        Goodness of fit.
    scale : ndarray, shape (n_terms,)
        RMS of each design column over the fitted samples.
    rank : int
        Numerical rank of the scaled design.
    uncertainty : Uncertainty or None
        Batch-means covariance of the coefficients.
    mass_sensitivity : ndarray, shape (n_terms,) or None
        d(coefficients)/dM of a fixed mass [SI per kg] (with ``acceleration``).
    solver : str
        ``"gram"`` (normal equations of the scaled design) or ``"tsqr"``.
    """

    names: tuple[str, ...]
    coefficients: np.ndarray
    statistics: FitStatistics
    scale: np.ndarray
    rank: int
    uncertainty: Uncertainty | None = None
    mass_sensitivity: np.ndarray | None = None
    solver: str = "gram"

    def as_dict(self) -> dict:
        return dict(zip(self.names, (float(c) for c in self.coefficients), strict=True))


def _chunks(n: int, size: int):
    return ((lo, min(lo + size, n)) for lo in range(0, n, size))


def _rows(columns, target, used, extra, lo, hi) -> np.ndarray:
    """[X | y (| a)] of the fitted samples of chunk lo:hi, shape (n_fitted, p + 1 (+ 1))."""
    keep = used[lo:hi]
    design = np.asarray(columns(lo, hi), dtype=float)
    parts = [design[keep], target[lo:hi][keep, None]]
    if extra is not None:
        parts.append(extra[lo:hi][keep, None])
    return np.hstack(parts)


def _solve_gram(gram: np.ndarray, n_terms: int, n_used: int, scale: np.ndarray) -> tuple:
    """(scaled solutions of the right-hand columns, rank, singular values) from G."""
    scaled = gram / np.outer(scale, scale)
    values, vectors = np.linalg.eigh(scaled[:n_terms, :n_terms])
    values, vectors = values[::-1], vectors[:, ::-1]
    singular = np.sqrt(np.maximum(values, 0.0))
    keep = singular > np.finfo(float).eps * max(n_used, n_terms) * singular[0]
    rhs = scaled[:n_terms, n_terms:]
    inverse = (vectors[:, keep] / values[keep]) @ vectors[:, keep].T
    return inverse @ rhs, int(keep.sum()), singular


def _solve_tsqr(columns, target, used, extra, scale, n_terms, size) -> tuple:
    """The same solve from the merged R factor of [X | y (| a)], by the SVD of R_xx."""
    triangle = None
    for lo, hi in _chunks(used.size, size):
        rows = _rows(columns, target, used, extra, lo, hi)
        stacked = rows if triangle is None else np.vstack([triangle, rows])
        triangle = np.linalg.qr(stacked, mode="r")
    triangle = triangle / scale
    left, singular, right = np.linalg.svd(triangle[:n_terms, :n_terms])
    keep = singular > np.finfo(float).eps * max(int(used.sum()), n_terms) * singular[0]
    projected = left[:, keep].T @ triangle[:n_terms, n_terms:]
    return right[keep].T @ (projected / singular[keep, None]), int(keep.sum()), singular


def _pilot(columns, target, used, n_terms: int) -> tuple:
    """(coefficients, target mean) of a column-scaled lstsq on a few short spans spread
    over the record (the whole record when it is short): the point the pass expands about."""
    n = used.size
    if n <= PILOT_SPANS * PILOT_SIZE:
        spans = [(0, n)]
    else:
        starts = np.linspace(0, n - PILOT_SIZE, PILOT_SPANS).astype(np.int64)
        spans = [(int(s), int(s) + PILOT_SIZE) for s in starts]
    design = [np.asarray(columns(lo, hi), dtype=float)[used[lo:hi]] for lo, hi in spans]
    design = np.vstack(design)
    y = np.concatenate([target[lo:hi][used[lo:hi]] for lo, hi in spans])
    if y.size == 0:
        return np.zeros(n_terms), 0.0
    scale = np.sqrt(np.einsum("ij,ij->j", design, design) / y.size)
    scale[scale == 0] = 1.0
    solution = np.linalg.lstsq(design / scale, y, rcond=None)[0]
    return solution / scale, float(np.mean(y))


def _chunk_grams(design, target, extra, used, start, mean, first, bounds, grams, work) -> float:
    """Add the Gram matrix of the used rows' [x | y - x.start | y - mean (| a)] of one
    chunk (rows are samples first, first + 1, ...) to the Gram matrix of each row's batch
    (``grams``, shape (B, w, w), upper triangle only); ``extra`` None: no column a;
    ``work``: buffers, shape (w, at least the chunk's rows) and (the chunk's rows,) bool.
    Returns the sum of y - mean over the used rows.

    The chunk's rows are the columns of a (w, m) block B, with the columns of the unused
    rows set to zero (exact zeros add nothing: no gather of the used rows, which took
    twice the products' time), and each batch's adds G[i, i:] += B[i:] @ B[i] (w
    matrix-vector products: OpenBLAS's syrk or gemm of a few columns takes twice as long
    here, on sub-blocks too).
    This was a numba kernel; numpy takes about twice its time (0.04 against 0.02 CPU-s at
    1e6 samples, 0.35 against 0.2 at 1e7), but the run then imports no numba, whose
    import and first dispatch cost ~1 s.  Zeroing instead of gathering: the pass over a
    given design of 1e7 samples (8 % unused) 0.45 CPU-s against 0.52-0.55 (a loaded VM).
    """
    buffer, unused = work
    m = used.size
    n_used = int(np.count_nonzero(used))
    if n_used == 0:
        return 0.0
    n_terms, width = start.size, grams.shape[1]
    block = buffer[:, :m]
    block[:n_terms] = design.T
    np.matmul(start, block[:n_terms], out=block[n_terms])
    np.subtract(target, block[n_terms], out=block[n_terms])
    np.subtract(target, mean, out=block[n_terms + 1])
    if extra is not None:
        block[n_terms + 2] = extra
    if n_used < m:
        np.logical_not(used, out=unused[:m])
        np.copyto(block, 0.0, where=unused[:m])  # every row of the block (broadcast)
    # the samples of each batch: columns splits[b]:splits[b + 1] of the block are in batch b
    splits = np.clip(bounds - first, 0, m)
    for batch in np.flatnonzero(np.diff(splits)):
        part = block[:, splits[batch] : splits[batch + 1]]
        for i in range(width):
            grams[batch, i, i:] += part[i:] @ part[i]
    return float(np.sum(block[n_terms + 1]))


def _pass(columns, target, used, extra, start, mean, bounds, size) -> tuple:
    """One pass: the Gram matrix of [X | r0 | y - mean (| a)] over the used samples of each
    batch of ``bounds`` (r0 = y - X ``start``), shape (B, w, w), and the sum of y - mean."""
    n_terms, n = start.size, used.size
    width = n_terms + 2 + (extra is not None)
    grams = np.zeros((bounds.size - 1, width, width))
    # one set of buffers for every chunk: no page faults
    work = np.empty((width, min(size, n))), np.empty(min(size, n), dtype=bool)
    total = 0.0
    for lo, hi in _chunks(n, size):
        design = np.asarray(columns(lo, hi), dtype=float)
        total += _chunk_grams(
            design,
            target[lo:hi],
            None if extra is None else extra[lo:hi],
            used[lo:hi],
            start,
            float(mean),
            lo,
            bounds,
            grams,
            work,
        )
    upper = np.triu(np.ones((width, width), dtype=bool), 1)
    grams.transpose(0, 2, 1)[:, upper] = grams[:, upper]
    return grams, total


def fit_in_chunks(
    columns: Callable,
    target: np.ndarray,
    used: np.ndarray,
    names,
    *,
    n_excluded: int,
    acceleration: np.ndarray | None = None,
    uncertainty: bool = True,
    n_batches: int = N_BATCHES,
    chunk_size: int = CHUNK,
) -> ChunkedFit:
    """Column-scaled least squares X c ~ y over the used samples, chunk by chunk.

    Parameters
    ----------
    columns : callable
        ``columns(lo, hi)`` gives the design rows of samples lo:hi, shape (hi - lo, n_terms).
    target : ndarray, shape (n_samples,)
        Transmitted force [N] of every sample.
    used : ndarray of bool, shape (n_samples,)
        The fitted samples.
    names : sequence of str
        Column names.
    n_excluded : int
        Samples left out (for the statistics).
    acceleration : ndarray, shape (n_samples,), optional
        Estimated x'' [m/s^2]: gives the sensitivity of the coefficients to a fixed mass.
    uncertainty : bool
        Compute the batch-means covariance (``n_batches`` batches of the record).
    chunk_size : int
        Samples per chunk (memory only; the result agrees to rounding).

    Returns
    -------
    ChunkedFit
    """
    names = tuple(names)
    n_terms = len(names)
    used = np.asarray(used, dtype=bool)
    target = np.asarray(target, dtype=float)
    n_used = int(np.count_nonzero(used))
    if n_used <= n_terms:
        raise InputError(f"only {n_used} usable rows for {n_terms} terms")
    size = max(int(chunk_size), 1)
    start, mean = _pilot(columns, target, used, n_terms)
    bounds = batch_bounds(used.size, n_used, n_batches)
    grams, total = _pass(columns, target, used, acceleration, start, mean, bounds, size)
    gram = grams.sum(axis=0)
    scale = np.sqrt(np.diag(gram) / n_used)
    zero = [names[i] for i in np.flatnonzero(scale[:n_terms] == 0)]
    if zero:
        raise InputError(
            f"term(s) {', '.join(zero)} are zero on every used sample; "
            "the data cannot identify them"
        )
    scale[n_terms:] = 1.0  # the right-hand sides stay in their units
    rhs = [n_terms] + ([n_terms + 2] if acceleration is not None else [])
    solve = np.r_[:n_terms, rhs]  # [X | r0 (| a)]: the correction to the pilot's coefficients
    solution, rank, singular = _solve_gram(
        gram[np.ix_(solve, solve)], n_terms, n_used, scale[solve]
    )
    step = solution[:, 0] / scale[:n_terms]
    solver = "gram"
    condition = float(singular[0] / singular[-1]) if singular[-1] > 0 else float("inf")
    if not condition <= GRAM_CONDITION:
        solver = "tsqr"
        solution, rank, singular = _solve_tsqr(
            columns, target, used, acceleration, scale[solve], n_terms, size
        )
        step = solution[:, 0] / scale[:n_terms] - start
        condition = float(singular[0] / singular[-1]) if singular[-1] > 0 else float("inf")
    rank = numerical_rank(singular)  # the rule of every engine, whatever the solver
    condition = condition_of(singular, rank)  # infinite when rank deficient, as every engine
    coefficients = start + step
    statistics = _statistics(gram, step, total, mean, n_used)
    stats = FitStatistics(
        statistics["rms"],
        statistics["r2"],
        statistics["normalised"],
        n_used,
        int(n_excluded),
        condition,
        "samples",
    )
    errors = None
    if uncertainty:
        # S_b = X_b^T r = X_b^T r0 - X_b^T X_b (c - start), per batch
        scores = grams[:, :n_terms, n_terms] - grams[:, :n_terms, :n_terms] @ step
        errors = batch_means_from_sums(
            gram[:n_terms, :n_terms],
            scores,
            coefficients,
            names,
            n_used=n_used,
            n_total=used.size,
        )
    sensitivity = None
    if acceleration is not None:
        sensitivity = -solution[:, 1] / scale[:n_terms]
    return ChunkedFit(
        names, coefficients, stats, scale[:n_terms], int(rank), errors, sensitivity, solver
    )


def _statistics(gram, step, total, mean, n_used) -> dict:
    """RMS residual, R^2 and normalised residual from the pass's Gram matrix.

    With r = r0 - X step: r^T r = r0^T r0 - 2 step^T X^T r0 + step^T X^T X step, each term
    small beside the target's (r0 is already the residual of a near solution); the target's
    sums are about its pilot mean, so neither sum cancels.
    """
    n_terms = step.size
    xx, xr = gram[:n_terms, :n_terms], gram[:n_terms, n_terms]
    rss = max(float(gram[n_terms, n_terms] - 2.0 * step @ xr + step @ xx @ step), 0.0)
    centred = float(gram[n_terms + 1, n_terms + 1])  # sum of (y - mean)^2
    tss = centred - total * total / n_used
    yss = centred + 2.0 * mean * total + n_used * mean * mean
    rms = float(np.sqrt(rss / n_used))
    rms_target = float(np.sqrt(max(yss, 0.0) / n_used))
    return {
        "rms": rms,
        "r2": 1.0 - rss / tss if tss > 0 else float("nan"),
        "normalised": rms / rms_target if rms_target > 0 else float("nan"),
    }
