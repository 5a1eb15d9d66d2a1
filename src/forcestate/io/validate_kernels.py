"""Compiled (numba) passes of the record checks of :mod:`forcestate.io.validate`.

Each is one O(n) loop over a channel, with no temporaries the size of the record; the
checks' rules and messages stay in :mod:`~forcestate.io.validate` (which imports this
module when it runs a check, so that importing the readers does not load numba).  Sums run
in blocks of ``BLOCK`` samples whose partial sums are then added, which keeps their
rounding near that of numpy's pairwise sums.
"""

from __future__ import annotations

import numba
import numpy as np

BLOCK = 4096


@numba.njit(cache=True, nogil=True, inline="always")
def _add(total, compensation, value):  # pragma: no cover
    """Neumaier's compensated sum: (total, compensation) after adding ``value``."""
    new = total + value
    if abs(total) >= abs(value):
        compensation += (total - new) + value
    else:
        compensation += (value - new) + total
    return new, compensation


@numba.njit(cache=True, nogil=True)
def time_steps(time, median):  # pragma: no cover
    """One pass over the steps of a time column [s] and its least-squares sums.

    Returns (first non-increasing sample or -1, gaps, first gap's step index or -1, that
    gap's length in median steps, sum_i (t_i - t_0), sum_i i (t_i - t_0)).  A gap is a step
    of more than 1.5 median steps within 0.25 of a whole number of them.  The sums are
    compensated (Neumaier): the rate from them is within an ulp or so of the exact line's.
    """
    n = time.size
    start = time[0]
    gaps, first_gap, first_ratio = 0, -1, 0.0
    total = total_c = weighted = weighted_c = 0.0
    for i in range(n):
        relative = time[i] - start
        total, total_c = _add(total, total_c, relative)
        weighted, weighted_c = _add(weighted, weighted_c, i * relative)
        if i == 0:
            continue
        step = time[i] - time[i - 1]
        if not step > 0:
            return i, gaps, first_gap, first_ratio, total + total_c, weighted + weighted_c
        ratio = step / median
        if ratio > 1.5 and abs(ratio - np.round(ratio)) < 0.25:
            if first_gap < 0:
                first_gap, first_ratio = i - 1, ratio
            gaps += 1
    return -1, gaps, first_gap, first_ratio, total + total_c, weighted + weighted_c


@numba.njit(cache=True, nogil=True)
def worst_deviation(time, step, start):  # pragma: no cover
    """(largest |t_i - (start + step i)| [s], its sample i), the first where several tie."""
    worst, where = -1.0, 0
    for i in range(time.size):
        deviation = abs(time[i] - (i * step + start))
        if deviation > worst:
            worst, where = deviation, i
    return worst, where


@numba.njit(cache=True, nogil=True)
def rail_samples(values, low, high):  # pragma: no cover
    """Samples at or beyond the rails (``>= high`` and ``<= low``), each counted only when
    two neighbours somewhere sit on that rail: (count at the upper, count at the lower)."""
    upper = lower = 0
    upper_run = lower_run = False
    previous_upper = previous_lower = False
    for k in range(values.size):
        at_upper = values[k] >= high
        at_lower = values[k] <= low
        upper += at_upper
        lower += at_lower
        upper_run |= at_upper and previous_upper
        lower_run |= at_lower and previous_lower
        previous_upper, previous_lower = at_upper, at_lower
    return (upper if upper_run else 0), (lower if lower_run else 0)


@numba.njit(cache=True, nogil=True)
def centred_squares(values, mean):  # pragma: no cover
    """sum_k (values[k] - mean)^2."""
    total = 0.0
    for lo in range(0, values.size, BLOCK):
        block = 0.0
        for k in range(lo, min(lo + BLOCK, values.size)):
            centred = values[k] - mean
            block += centred * centred
        total += block
    return total


@numba.njit(cache=True, nogil=True)
def sign_changes(values, mean, level):  # pragma: no cover
    """(changes, seen): of the samples more than ``level`` from ``mean`` (seen), how many
    times the side changes from one such sample to the next (hysteresis crossings)."""
    changes, seen, last = 0, 0, 0
    for k in range(values.size):
        centred = values[k] - mean
        sign = 1 if centred > level else (-1 if centred < -level else 0)
        if sign == 0:
            continue
        seen += 1
        if last != 0 and sign != last:
            changes += 1
        last = sign
    return changes, seen
