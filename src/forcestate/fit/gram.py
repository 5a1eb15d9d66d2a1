"""The linear fit from mergeable per-chunk statistics: no design of the whole record.

A fit of fixed terms on samples, F_T ~ X c, needs of the design X (n_used x p) only its
column-scaled Gram matrix, X^T y, y^T y and, for the batch-means uncertainty, the score
sums S_b = sum_{t in b} X_t r_t of the batches of :func:`~forcestate.fit.uncertainty.
batch_bounds`.  :func:`fit_in_chunks` builds X chunk by chunk (``CHUNK`` samples, from a
callable) and makes two passes:

1. the Gram matrix of [X | y | a] (a: the estimated acceleration, for the mass
   sensitivity -pinv(X) a of a fixed mass) and the column sums;
2. after solving, the residual r = y - X c of each chunk: its sums of squares and the
   batch score sums.

Solve: with the columns scaled to unit RMS (as :func:`~forcestate.fit.linear.fit_linear`
does), the scaled Gram G = D^-1 X^T X D^-1 has eigenvalues s_i^2, the squared singular
values of the scaled design; the rank counts s_i > eps max(n, p) s_max (numpy's
``lstsq`` rule) and c = D^-1 V diag(1/s^2) V^T D^-1 X^T y over them.  The normal
equations lose accuracy as the square of the condition number, so when the scaled design's
condition exceeds ``GRAM_CONDITION`` (1e4, where the fit already warns) the first pass is
repeated as a TSQR: the R factor of [X | y | a] merged chunk by chunk (QR of the stacked
triangles), solved like ``lstsq`` on the small triangle; the result then agrees with a
``lstsq`` of the whole design to rounding whatever the conditioning.

Memory: a few chunks of p columns, whatever the record's length; time: the p-column
design is built twice, each time in cache-sized pieces.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from forcestate.errors import InputError
from forcestate.fit.linear import FitStatistics
from forcestate.fit.uncertainty import (
    N_BATCHES,
    Uncertainty,
    batch_bounds,
    batch_means_from_sums,
)

CHUNK = 1 << 16  # samples per chunk of the design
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
    n_used = int(used.sum())
    if n_used <= n_terms:
        raise InputError(f"only {n_used} usable rows for {n_terms} terms")
    size = max(int(chunk_size), 1)
    width = n_terms + 1 + (acceleration is not None)
    gram, sums = np.zeros((width, width)), np.zeros(width)
    for lo, hi in _chunks(used.size, size):
        rows = _rows(columns, target, used, acceleration, lo, hi)
        gram += rows.T @ rows
        sums += rows.sum(axis=0)
    scale = np.sqrt(np.diag(gram) / n_used)
    zero = [names[i] for i in np.flatnonzero(scale[:n_terms] == 0)]
    if zero:
        raise InputError(
            f"term(s) {', '.join(zero)} are zero on every used sample; "
            "the data cannot identify them"
        )
    scale[n_terms:] = 1.0  # the right-hand sides stay in their units
    solution, rank, singular = _solve_gram(gram, n_terms, n_used, scale)
    solver = "gram"
    condition = float(singular[0] / singular[-1]) if singular[-1] > 0 else float("inf")
    if not condition <= GRAM_CONDITION:
        solver = "tsqr"
        solution, rank, singular = _solve_tsqr(
            columns, target, used, acceleration, scale, n_terms, size
        )
        condition = float(singular[0] / singular[-1]) if singular[-1] > 0 else float("inf")
    coefficients = solution[:, 0] / scale[:n_terms]
    statistics, batch_sums = _residual_pass(
        columns, target, used, coefficients, sums[n_terms] / n_used, n_batches, size, uncertainty
    )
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
        errors = batch_means_from_sums(
            gram[:n_terms, :n_terms],
            batch_sums,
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


def _residual_pass(columns, target, used, coefficients, mean, n_batches, size, batches):
    """Residual sums of squares and (with ``batches``) the batch score sums S_b."""
    n_terms = coefficients.size
    bounds = batch_bounds(used.size, int(used.sum()), n_batches)
    n_b = bounds.size - 1
    batch_sums = np.zeros((n_b, n_terms))
    rss = tss = yss = 0.0
    for lo, hi in _chunks(used.size, size):
        keep = used[lo:hi]
        design = np.asarray(columns(lo, hi), dtype=float)[keep]
        y = target[lo:hi][keep]
        residual = y - design @ coefficients
        rss += float(residual @ residual)
        tss += float(np.sum((y - mean) ** 2))
        yss += float(y @ y)
        if batches and residual.size:
            index = lo + np.flatnonzero(keep)
            batch = np.clip(np.searchsorted(bounds, index, side="right") - 1, 0, n_b - 1)
            scores = design * residual[:, None]
            for j in range(n_terms):
                batch_sums[:, j] += np.bincount(batch, weights=scores[:, j], minlength=n_b)
    n_used = int(used.sum())
    rms = float(np.sqrt(rss / n_used))
    rms_target = float(np.sqrt(yss / n_used))
    return {
        "rms": rms,
        "r2": 1.0 - rss / tss if tss > 0 else float("nan"),
        "normalised": rms / rms_target if rms_target > 0 else float("nan"),
    }, batch_sums
