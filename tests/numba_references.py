"""The numba kernels that numpy replaced (kept verbatim as the tests' reference).

The package's record checks, map binning, Gram pass and gain restoration were numba
kernels; they are numpy now (so a default run does not import numba).  The tests compare
the numpy versions with these, copied from the package before the change.
"""

from __future__ import annotations

import numba
import numpy as np

BLOCK = 4096
BLOCK_ROWS = 256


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


@numba.njit(cache=True, nogil=True)
def _axis(values, lo, hi, edges, even, out):  # pragma: no cover
    """out[k - lo] = searchsorted(edges, values[k], side="right") - 1 for k in lo:hi,
    from arithmetic when ``even`` (a loop of its own: a call per sample is far slower)."""
    n = edges.size - 1
    if not even:
        for k in range(lo, hi):
            out[k - lo] = np.searchsorted(edges, values[k], side="right") - 1
        return
    first = edges[0]
    width = (edges[n] - first) / n
    for k in range(lo, hi):
        value = values[k]
        index = int(min(max(np.floor((value - first) / width), -1.0), float(n)))
        if index >= 0 and value < edges[index]:  # below its lower edge: one down
            index -= 1
        if index < n and value >= edges[index + 1]:  # at or above its upper edge: one up
            index += 1
        out[k - lo] = index


@numba.njit(cache=True, nogil=True)
def _block_cells(x, v, lo, hi, x_edges, x_even, v_edges, v_even, ix, iv, out):  # pragma: no cover
    """out[k - lo] = flat cell (ix * n_v + iv) of sample k for k in lo:hi, -1 outside the
    grid; ``ix`` and ``iv`` are the axes' index buffers (at least hi - lo long)."""
    nx, nv = x_edges.size - 1, v_edges.size - 1
    _axis(x, lo, hi, x_edges, x_even, ix)
    _axis(v, lo, hi, v_edges, v_even, iv)
    for k in range(hi - lo):
        a, b = ix[k], iv[k]
        out[k] = a * nv + b if (0 <= a < nx and 0 <= b < nv) else -1


@numba.njit(cache=True, nogil=True)
def cells(x, v, x_edges, x_even, v_edges, v_even, out):  # pragma: no cover
    """out[k] = flat cell (ix * n_v + iv) of sample k, -1 outside the grid."""
    ix, iv = np.empty(BLOCK, np.int64), np.empty(BLOCK, np.int64)
    for lo in range(0, x.size, BLOCK):
        hi = min(lo + BLOCK, x.size)
        _block_cells(x, v, lo, hi, x_edges, x_even, v_edges, v_even, ix, iv, out[lo:hi])


@numba.njit(cache=True, nogil=True)
def masked_range(x, v, mask):  # pragma: no cover
    """(min x, max x, min v, max v, count) over the samples where ``mask`` (all: size 0)."""
    lo_x, hi_x, lo_v, hi_v = np.inf, -np.inf, np.inf, -np.inf
    count = 0
    for k in range(x.size):
        if mask.size and not mask[k]:
            continue
        lo_x, hi_x = min(lo_x, x[k]), max(hi_x, x[k])
        lo_v, hi_v = min(lo_v, v[k]), max(hi_v, v[k])
        count += 1
    return lo_x, hi_x, lo_v, hi_v, count


@numba.njit(cache=True, nogil=True)
def masked_squares(values, mask):  # pragma: no cover
    """(sum of values[k]^2, count) over the samples where ``mask``."""
    total = 0.0
    count = 0
    for k in range(values.size):
        if mask[k]:
            total += values[k] * values[k]
            count += 1
    return total, count


@numba.njit(cache=True, nogil=True)
def cell_sums(
    x, v, force, mask, x_edges, x_even, v_edges, v_even, count, total, squares
):  # pragma: no cover
    """Add each sample's count, F_T and F_T^2 to its cell (flat arrays of n_x * n_v).

    Samples outside the grid, or where ``mask`` is False (size 0: every sample), are left
    out.
    """
    ix, iv = np.empty(BLOCK, np.int64), np.empty(BLOCK, np.int64)
    flat = np.empty(BLOCK, np.int64)
    for lo in range(0, x.size, BLOCK):
        hi = min(lo + BLOCK, x.size)
        _block_cells(x, v, lo, hi, x_edges, x_even, v_edges, v_even, ix, iv, flat)
        for k in range(hi - lo):
            cell = flat[k]
            if cell < 0 or (mask.size and not mask[lo + k]):
                continue
            value = force[lo + k]
            count[cell] += 1
            total[cell] += value
            squares[cell] += value * value


@numba.njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def _dot(a, b, count):  # pragma: no cover
    """sum(a[:count] * b[:count]), vectorised (the order of the sum is the compiler's)."""
    total = 0.0
    for k in range(count):
        total += a[k] * b[k]
    return total


@numba.njit(cache=True, nogil=True)
def _flush(block, count, grams, batch):  # pragma: no cover
    """Add the Gram matrix (upper triangle) of the block's first ``count`` rows to a batch."""
    width = block.shape[0]
    for i in range(width):
        for j in range(i, width):
            grams[batch, i, j] += _dot(block[i], block[j], count)


@numba.njit(cache=True, nogil=True)
def _accumulate(design, target, extra, used, start, mean, first, bounds, grams):  # pragma: no cover
    """Add the outer products (upper triangle) of each used row's [x | y - x.start |
    y - mean (| a)] to the Gram matrix of its batch, gathering ``BLOCK_ROWS`` rows at a time
    column by column; rows are samples first, first + 1, ...  ``extra`` of length 0: no
    column a.  Returns the sum of y - mean over the used rows."""
    rows, n_terms = design.shape
    width = grams.shape[1]
    block = np.empty((width, BLOCK_ROWS))
    count, batch, total = 0, 0, 0.0
    for k in range(rows):
        if not used[k]:
            continue
        if first + k >= bounds[batch + 1]:
            _flush(block, count, grams, batch)
            count = 0
            while first + k >= bounds[batch + 1]:
                batch += 1
        fitted = 0.0
        for j in range(n_terms):
            block[j, count] = design[k, j]
            fitted += design[k, j] * start[j]
        block[n_terms, count] = target[k] - fitted
        block[n_terms + 1, count] = target[k] - mean
        if extra.size:
            block[n_terms + 2, count] = extra[k]
        total += block[n_terms + 1, count]
        count += 1
        if count == BLOCK_ROWS:
            _flush(block, count, grams, batch)
            count = 0
    _flush(block, count, grams, batch)
    return total


@numba.njit(cache=True, nogil=True)
def five_taps(values, taps, before, after, out):  # pragma: no cover
    """out[k] = sum_j taps[4 - j] values[k - 2 + j], j = 0..4, summed in that order.

    ``before`` and ``after``: the two samples past either end (values[-2], values[-1] and
    values[n], values[n + 1]).  ``out`` may be ``values`` itself: the two samples behind are
    kept as they were, the two ahead are not written yet.
    """
    n = values.size
    back2, back1 = before[0], before[1]
    for k in range(n):
        here = values[k]
        if k + 2 < n:  # the interior (the branch is predicted)
            ahead1, ahead2 = values[k + 1], values[k + 2]
        elif k + 1 < n:
            ahead1, ahead2 = values[k + 1], after[0]
        else:
            ahead1, ahead2 = after[0], after[1]
        total = back2 * taps[4]
        total += taps[3] * back1
        total += taps[2] * here
        total += taps[1] * ahead1
        total += taps[0] * ahead2
        out[k] = total
        back2, back1 = back1, here


# forcestate.zero_phase (the band filter of a fitted mass), before its modal form in numpy
@numba.njit(cache=True, nogil=True)
def sosfilt_columns(sos, values, zi, backward):  # pragma: no cover - compiled
    """Filter every column of ``values`` (n, m) in place, last row first with
    ``backward``, from the section states ``zi`` (m, n_sections, 2): scipy's sosfilt."""
    n, m = values.shape
    for step in range(n):
        i = n - 1 - step if backward else step
        for col in range(m):
            current = values[i, col]
            for s in range(sos.shape[0]):
                new = sos[s, 0] * current + zi[col, s, 0]
                zi[col, s, 0] = sos[s, 1] * current - sos[s, 4] * new + zi[col, s, 1]
                zi[col, s, 1] = sos[s, 2] * current - sos[s, 5] * new
                current = new
            values[i, col] = current
