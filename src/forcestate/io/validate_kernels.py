"""Vectorised (numpy) passes of the record checks of :mod:`forcestate.io.validate`.

Each is one O(n) pass over a channel in blocks of ``BLOCK`` samples, so the temporaries
stay a few hundred kB whatever the record's length; the checks' rules and messages stay
in :mod:`~forcestate.io.validate`.  These were numba loops; numpy takes ~1.5x their time
(0.02 against 0.014 CPU-s for the five passes at 1e6 samples, 0.19 against 0.12 at 1e7),
and a run that imports no numba saves ~1 s of start-up (``import numba`` and the first
dispatch of its cached kernels).  The integer results
(counts, first positions) are those of the loops exactly; the sums are blocked (pairwise
within numpy's reductions, compensated across blocks), within a few ulp of the exact sum.
"""

from __future__ import annotations

import math

import numpy as np

BLOCK = 1 << 16  # samples per block of a pass (its temporaries: a few arrays of 512 kB)


def _blocks(n: int, size: int = BLOCK):
    return ((lo, min(lo + size, n)) for lo in range(0, n, size))


def time_steps(time: np.ndarray, median: float) -> tuple:
    """One pass over the steps of a time column [s] and its least-squares sums.

    Parameters
    ----------
    time : ndarray, shape (n_samples,)
        Times t_i [s], n_samples >= 1.
    median : float
        The median step [s].

    Returns
    -------
    tuple
        (first non-increasing sample or -1, gaps, first gap's step index or -1, that gap's
        length in median steps, sum_i (t_i - t_0) [s], sum_i i (t_i - t_0) [s]).  A gap is
        a step of more than 1.5 median steps within 0.25 of a whole number of them; the
        gaps are those before the first non-increasing sample, where the pass stops (the
        sums then run up to that sample).  The sums add the blocks' pairwise sums with
        :func:`math.fsum`.
    """
    n = time.size
    start = time[0]
    gaps, first_gap, first_ratio = 0, -1, 0.0
    totals, weighted = [], []
    for lo, hi in _blocks(n):
        steps = np.diff(time[max(lo - 1, 0) : hi])  # the steps into samples max(lo, 1):hi
        first = max(lo, 1)
        bad = np.flatnonzero(~(steps > 0))
        # the pass stops at the first non-increasing sample, which is summed, its step not
        stop = hi if bad.size == 0 else first + int(bad[0])
        with np.errstate(divide="ignore", invalid="ignore"):  # a zero median: as the loop
            ratio = steps[: stop - first] / median
            gap = (ratio > 1.5) & (np.abs(ratio - np.round(ratio)) < 0.25)
        count = int(np.count_nonzero(gap))
        if count and first_gap < 0:
            where = int(np.argmax(gap))
            first_gap, first_ratio = first + where - 1, float(ratio[where])
        gaps += count
        end = min(stop + 1, hi)
        relative = time[lo:end] - start
        totals.append(float(np.sum(relative)))
        weighted.append(float(np.dot(np.arange(lo, end, dtype=float), relative)))
        if bad.size:
            return stop, gaps, first_gap, first_ratio, math.fsum(totals), math.fsum(weighted)
    return -1, gaps, first_gap, first_ratio, math.fsum(totals), math.fsum(weighted)


def worst_deviation(time: np.ndarray, step: float, start: float) -> tuple:
    """(largest |t_i - (start + step i)| [s], its sample i), the first where several tie.

    ``time``: shape (n_samples,) [s]; ``step`` [s] and ``start`` [s] the line's.  A NaN
    deviation never counts as the largest (-1.0, 0 when every one is NaN or there are none).
    """
    worst, where = -1.0, 0
    for lo, hi in _blocks(time.size):
        deviation = np.abs(time[lo:hi] - (np.arange(lo, hi, dtype=float) * step + start))
        deviation[np.isnan(deviation)] = -np.inf
        k = int(np.argmax(deviation))
        if deviation[k] > worst:
            worst, where = float(deviation[k]), lo + k
    return worst, where


def rail_samples(values: np.ndarray, low: float, high: float) -> tuple:
    """Samples at or beyond the rails (``>= high`` and ``<= low``), each counted only when
    two neighbours somewhere sit on that rail: (count at the upper, count at the lower).

    ``values``: shape (n_samples,); ``low`` and ``high`` in its unit (NaN sits on neither).
    """
    upper = lower = 0
    upper_run = lower_run = False
    previous_upper = previous_lower = False
    for lo, hi in _blocks(values.size):
        block = values[lo:hi]
        at_upper, at_lower = block >= high, block <= low
        upper += int(np.count_nonzero(at_upper))
        lower += int(np.count_nonzero(at_lower))
        upper_run = upper_run or bool(
            (previous_upper and at_upper[0]) or np.any(at_upper[1:] & at_upper[:-1])
        )
        lower_run = lower_run or bool(
            (previous_lower and at_lower[0]) or np.any(at_lower[1:] & at_lower[:-1])
        )
        previous_upper, previous_lower = bool(at_upper[-1]), bool(at_lower[-1])
    return (upper if upper_run else 0), (lower if lower_run else 0)


def centred_squares(values: np.ndarray, mean: float) -> float:
    """sum_k (values[k] - mean)^2 of ``values`` (shape (n_samples,)), in its unit squared."""
    totals = []
    for lo, hi in _blocks(values.size):
        centred = values[lo:hi] - mean
        totals.append(float(np.dot(centred, centred)))
    return math.fsum(totals)


def sign_changes(values: np.ndarray, mean: float, level: float) -> tuple:
    """(changes, seen): of the samples more than ``level`` from ``mean`` (seen), how many
    times the side changes from one such sample to the next (hysteresis crossings).

    ``values``: shape (n_samples,); ``mean`` and ``level`` in its unit.
    """
    changes, seen, last = 0, 0, 0
    for lo, hi in _blocks(values.size):
        centred = values[lo:hi] - mean
        above = centred[(centred > level) | (centred < -level)] > 0  # the side of each
        if above.size == 0:
            continue
        seen += above.size
        changes += int(np.count_nonzero(above[1:] != above[:-1]))
        side = 1 if above[0] else -1
        changes += last != 0 and side != last
        last = 1 if above[-1] else -1
    return changes, seen
