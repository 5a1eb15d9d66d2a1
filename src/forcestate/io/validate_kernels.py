"""Vectorised (numpy) passes of the record checks of :mod:`forcestate.io.validate`.

Each is one O(n) pass over a channel in blocks of ``BLOCK`` samples, so the temporaries
stay a few hundred kB whatever the record's length; the checks' rules and messages stay
in :mod:`~forcestate.io.validate`.  These were numba loops; numpy takes ~1.5x their time
(0.02 against 0.014 CPU-s for the five passes at 1e6 samples, 0.19 against 0.12 at 1e7),
and a run that imports no numba saves ~1 s of start-up (``import numba`` and the first
dispatch of its cached kernels).  Each pass makes its block buffers once and writes into
them (``out=``): fresh temporaries per block cost page faults, 1.5-2x the time (the
record checks of a 1e7-sample record: 0.49 CPU-s with fresh temporaries, 0.31 with the
buffers, the gap test screened and the rail pairs looked for only until found).  The
integer results
(counts, first positions) are those of the loops exactly; the sums are blocked (pairwise
within numpy's reductions, compensated across blocks), within a few ulp of the exact sum.
"""

from __future__ import annotations

import math

import numpy as np

BLOCK = 1 << 16  # samples per block of a pass (its temporaries: a few arrays of 512 kB)


def _blocks(n: int, size: int = BLOCK):
    return ((lo, min(lo + size, n)) for lo in range(0, n, size))


def _index(size: int) -> np.ndarray:
    """0, 1, ..., size - 1 as floats (a block's sample index, less the block's start)."""
    return np.arange(size, dtype=float)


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

    Notes
    -----
    The buffers are made once (fresh block temporaries cost page faults, 3x the time), and
    with a positive finite median only the steps over 1.4 median steps (a superset of
    those with step / median > 1.5) get the whole-number test.
    """
    n = time.size
    start = time[0]
    gaps, first_gap, first_ratio = 0, -1, 0.0
    totals, weighted = [], []
    size = min(BLOCK, n)
    index, steps, relative = _index(size + 1), np.empty(size), np.empty(size + 1)
    flag = np.empty(size, dtype=bool)
    normal = np.isfinite(median) and median >= np.finfo(float).tiny
    screen = 1.4 * median if normal else None
    for lo, hi in _blocks(n):
        first = max(lo, 1)
        m = hi - first  # the steps into samples first:hi
        np.subtract(time[first:hi], time[first - 1 : hi - 1], out=steps[:m])
        np.greater(steps[:m], 0, out=flag[:m])
        stop = hi
        if not flag[:m].all():  # the pass stops at the first non-increasing sample
            stop = first + int(np.argmin(flag[:m]))
        m = stop - first
        count = 0
        if screen is None:
            candidates = np.arange(m)
        else:
            np.greater(steps[:m], screen, out=flag[:m])
            candidates = np.flatnonzero(flag[:m])
        if candidates.size:
            with np.errstate(divide="ignore", over="ignore", invalid="ignore"):  # as the loop
                ratio = steps[candidates] / median
                gap = (ratio > 1.5) & (np.abs(ratio - np.round(ratio)) < 0.25)
            count = int(np.count_nonzero(gap))
            if count and first_gap < 0:
                where = int(np.argmax(gap))
                first_gap, first_ratio = first + int(candidates[where]) - 1, float(ratio[where])
        gaps += count
        end = min(stop + 1, hi)
        block = relative[: end - lo]
        np.subtract(time[lo:end], start, out=block)
        totals.append(float(np.sum(block)))
        position = steps[: end - lo]  # its steps are used up
        np.add(index[: end - lo], lo, out=position)  # whole numbers: exactly lo, lo + 1, ...
        weighted.append(float(np.dot(position, block)))
        if stop < hi:
            return stop, gaps, first_gap, first_ratio, math.fsum(totals), math.fsum(weighted)
    return -1, gaps, first_gap, first_ratio, math.fsum(totals), math.fsum(weighted)


def worst_deviation(time: np.ndarray, step: float, start: float) -> tuple:
    """(largest |t_i - (start + step i)| [s], its sample i), the first where several tie.

    ``time``: shape (n_samples,) [s]; ``step`` [s] and ``start`` [s] the line's.  A NaN
    deviation never counts as the largest (-1.0, 0 when every one is NaN or there are none).
    """
    worst, where = -1.0, 0
    size = min(BLOCK, time.size)
    index, deviation = _index(size), np.empty(size)
    for lo, hi in _blocks(time.size):
        block = deviation[: hi - lo]
        np.add(index[: hi - lo], lo, out=block)  # exactly lo, lo + 1, ...
        np.multiply(block, step, out=block)
        np.add(block, start, out=block)
        np.subtract(time[lo:hi], block, out=block)
        np.abs(block, out=block)
        k = int(np.argmax(block))  # the first NaN, when there is one
        if np.isnan(block[k]):
            block[np.isnan(block)] = -np.inf
            k = int(np.argmax(block))
        if block[k] > worst:
            worst, where = float(block[k]), lo + k
    return worst, where


def _flagged_samples(n: int, flag) -> tuple:
    """(count at the upper rail, count at the lower) of the samples ``flag`` marks, each
    side's count kept only when two neighbours somewhere are both marked (else 0).

    ``flag(lo, hi, side, out)`` writes the marks of samples ``lo:hi`` of side 0 (upper) or
    1 (lower) into the bool array ``out``.  The neighbours are looked at only in blocks
    with a mark, until a side's first pair is found.
    """
    counts = [0, 0]
    runs = [False, False]
    previous = [False, False]
    size = min(BLOCK, n)
    at, pair = np.empty(size, dtype=bool), np.empty(max(size - 1, 0), dtype=bool)
    for lo, hi in _blocks(n):
        m = hi - lo
        for side in (0, 1):
            flags = at[:m]
            flag(lo, hi, side, flags)
            count = int(np.count_nonzero(flags))
            counts[side] += count
            if count and not runs[side]:
                np.logical_and(flags[1:], flags[:-1], out=pair[: m - 1])
                runs[side] = bool((previous[side] and flags[0]) or pair[: m - 1].any())
            previous[side] = bool(flags[-1])
    return (counts[0] if runs[0] else 0), (counts[1] if runs[1] else 0)


def rail_samples(values: np.ndarray, low: float, high: float) -> tuple:
    """Samples at or beyond the rails (``>= high`` and ``<= low``), each counted only when
    two neighbours somewhere sit on that rail: (count at the upper, count at the lower).

    ``values``: shape (n_samples,); ``low`` and ``high`` in its unit (NaN sits on neither).
    Buffers made once; the neighbours are looked at only in blocks with a sample on the
    rail, until a rail's first pair is found.
    """

    def on_rail(lo, hi, side, out):
        compare, rail = (np.greater_equal, high) if side == 0 else (np.less_equal, low)
        compare(values[lo:hi], rail, out=out)

    return _flagged_samples(values.size, on_rail)


def moving_rail_samples(
    values: np.ndarray, low: float, high: float, motion: np.ndarray, centre: float, level: float
) -> tuple:
    """Samples on a rail of ``values`` where ``|motion - centre| > level``, counted as
    :func:`rail_samples` counts: (count at the upper, count at the lower), each kept only
    when two neighbouring samples are both on that rail and both moving.

    ``values`` and ``motion``: shape (n_samples,), ``motion`` a second channel of the same
    samples (the acceleration of a displacement), ``centre`` and ``level`` in its unit.
    ``motion`` is read only in blocks with a sample on the rail.
    """
    size = min(BLOCK, values.size)
    deviation, moving = np.empty(size), np.empty(size, dtype=bool)

    def on_rail_moving(lo, hi, side, out):
        compare, rail = (np.greater_equal, high) if side == 0 else (np.less_equal, low)
        compare(values[lo:hi], rail, out=out)
        if out.any():
            m = hi - lo
            np.subtract(motion[lo:hi], centre, out=deviation[:m])
            np.abs(deviation[:m], out=deviation[:m])
            np.greater(deviation[:m], level, out=moving[:m])
            np.logical_and(out, moving[:m], out=out)

    return _flagged_samples(values.size, on_rail_moving)


def rail_excursions(values: np.ndarray, low: float, high: float, middle: float) -> tuple:
    """How many separate excursions reach each rail: (upper, lower).

    An upper excursion is a maximal run of samples ``> middle``; it reaches the rail when
    one of its samples is ``>= high`` (lower: ``< middle`` and ``<= low``).  ``values``:
    shape (n_samples,); ``low <= middle <= high`` in its unit (NaN is on no side).
    Numbered by a cumulative sum of the excursions' starts within each block, carried
    across blocks; buffers made once.
    """
    counts = [0, 0]
    inside = [False, False]  # the block's last sample was beyond the middle
    held = [False, False]  # ... and its excursion already reached the rail
    size = min(BLOCK, values.size)
    beyond, at, start = (np.empty(size, dtype=bool) for _ in range(3))
    number = np.empty(size, dtype=np.int64)
    sides = ((np.greater, np.greater_equal, high), (np.less, np.less_equal, low))
    for lo, hi in _blocks(values.size):
        block, m = values[lo:hi], hi - lo
        for side, (outside, on, rail) in enumerate(sides):
            outside(block, middle, out=beyond[:m])
            on(block, rail, out=at[:m])
            np.logical_not(beyond[: m - 1], out=start[1:m])
            np.logical_and(start[1:m], beyond[1:m], out=start[1:m])
            start[0] = beyond[0] and not inside[side]
            np.cumsum(start[:m], out=number[:m])  # 0: the excursion going on at lo
            reached = number[:m][at[:m]]
            last = int(number[m - 1])
            if reached.size:
                counts[side] += 1 + int(np.count_nonzero(reached[1:] != reached[:-1]))
                counts[side] -= bool(reached[0] == 0 and held[side])  # counted before lo
                held[side] = bool(reached[-1] == last and beyond[m - 1])
            else:
                held[side] = held[side] and last == 0 and bool(beyond[m - 1])
            inside[side] = bool(beyond[m - 1])
    return counts[0], counts[1]


def centred_squares(values: np.ndarray, mean: float, scale: float = 1.0) -> float:
    """sum_k ((values[k] - mean) * scale)^2 of ``values`` (shape (n_samples,)), in its unit
    squared times ``scale``^2 (a power of two keeps the sum exact but for the scaling, and
    out of underflow for tiny values)."""
    totals = []
    centred = np.empty(min(BLOCK, values.size))
    for lo, hi in _blocks(values.size):
        block = centred[: hi - lo]
        np.subtract(values[lo:hi], mean, out=block)
        if scale != 1.0:
            np.multiply(block, scale, out=block)
        totals.append(float(np.dot(block, block)))
    return math.fsum(totals)


def sign_changes(values: np.ndarray, mean: float, level: float) -> tuple:
    """(changes, seen): of the samples more than ``level`` from ``mean`` (seen), how many
    times the side changes from one such sample to the next (hysteresis crossings).

    ``values``: shape (n_samples,); ``mean`` and ``level`` in its unit.
    """
    changes, seen, last = 0, 0, 0
    size = min(BLOCK, values.size)
    centred, far, below = np.empty(size), np.empty(size, dtype=bool), np.empty(size, dtype=bool)
    for lo, hi in _blocks(values.size):
        m = hi - lo
        block = centred[:m]
        np.subtract(values[lo:hi], mean, out=block)
        np.greater(block, level, out=far[:m])
        np.less(block, -level, out=below[:m])
        np.logical_or(far[:m], below[:m], out=far[:m])
        np.greater(block, 0, out=below[:m])
        above = below[:m][far[:m]]  # the side of each
        if above.size == 0:
            continue
        seen += above.size
        changes += int(np.count_nonzero(above[1:] != above[:-1]))
        side = 1 if above[0] else -1
        changes += last != 0 and side != last
        last = 1 if above[-1] else -1
    return changes, seen
