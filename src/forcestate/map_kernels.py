"""Compiled (numba) loops of the force-state map: the cell of a sample and the cell sums.

Kept apart from :mod:`forcestate.forcemap` so that importing the map's classes does not
load numba.  The cell rule is :func:`forcestate.forcemap.cell_index`'s: on evenly spaced
edges the bin from arithmetic, floor((value - e_0) / width), then moved by one where
rounding put it beside an edge, so that a value on an edge lands where
``searchsorted(edges, value, side="right") - 1`` puts it; uneven edges use the search.
"""

from __future__ import annotations

import numba
import numpy as np

BLOCK = 4096  # samples binned per block (two small index buffers)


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
