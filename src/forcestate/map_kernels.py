"""Vectorised (numpy) passes of the force-state map: the cell of a sample and the cell sums.

The cell rule is :func:`forcestate.forcemap.cell_index`'s: on evenly spaced edges the bin
from arithmetic, floor((value - e_0) / width), then moved by one where rounding put it
beside an edge, so that a value on an edge lands where ``searchsorted(edges, value,
side="right") - 1`` puts it; uneven edges use the search (:class:`_Binner`).  Each pass
runs in blocks of ``BLOCK`` samples with buffers made once (a few of 256 kB).  These were
numba loops; numpy takes about twice their time (0.06 against 0.03 CPU-s for the map's
passes at 1e6 samples, 0.6 against 0.3 at 1e7), but a run that imports no numba saves
~1.7 CPU-s of start-up (``import numba`` 0.75-0.95, the first dispatch of a cached kernel
~0.9), more than numba saves even at 1e7 (~0.5 CPU-s over this module's, the record
checks', the Gram and the restoration passes together; the break-even is near 3e7
samples), so there is no numba branch for long records.  The cell sums add each block's
:func:`numpy.bincount` (samples in order within a cell) to the totals: the counts are
exact, the sums within a few ulp.
"""

from __future__ import annotations

import numpy as np

BLOCK = 1 << 15  # samples binned per block (its buffers: a few of 256 kB, reused)


EDGE_SLACK = 1e-9  # evenly spaced edges (forcemap._even) may stray this much of a width each


def _slack(edges: np.ndarray) -> float:
    """Bound, in cell widths, on |(value - e_0) / width computed - the position of value
    among the actual edges|: their deviation from the arithmetic grid (``EDGE_SLACK`` per
    edge, accumulating) and the rounding of the arithmetic (a few ulp of |e_0|, |e_n|)."""
    n = edges.size - 1
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        width = (edges[n] - edges[0]) / n
        scale = (abs(edges[0]) + abs(edges[n])) / width + n
        return float(EDGE_SLACK * n + 64.0 * np.finfo(float).eps * scale)


def _arithmetic(edges: np.ndarray, even: bool) -> tuple | None:
    """(n / (e_n - e_0), 1 - slack - e_0 n / (e_n - e_0)) of even edges whose slack
    (:func:`_slack`) is under 1/4 of a width and whose scale is finite; else None."""
    if not even:
        return None
    n = edges.size - 1
    slack = _slack(edges)
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        scale = n / (edges[n] - edges[0])
        offset = 1.0 - slack - edges[0] * scale
    if not (slack < 0.25 and np.isfinite(scale) and np.isfinite(offset)):
        return None
    return float(scale), float(offset)


class _Binner:
    """The cell rule over blocks of up to ``BLOCK`` samples, with buffers made once per
    call of a pass (fresh temporaries per block cost page faults: twice the time here).

    An axis gives j = searchsorted(edges, value, side="right") in 0 .. n + 1 (index + 1).
    On even edges j0 = floor((value - e_0) / width - s) + 1, with s the bound of
    :func:`_slack` (< 1/4 of a width), is j or j - 1, never more: one up where the value is
    at or above ext[j0] (ext = [edges, nan]; NaN compares False, no move past the end)
    makes it j.  Uneven edges (or a slack of 1/4 width or more) use the search.  A table
    of the (n_x + 2) (n_v + 2) pairs (j_x, j_v) gives the flat cell, or ``outside`` for
    the pairs off the grid.
    """

    def __init__(self, x_edges, x_even, v_edges, v_even, size, outside=-1):
        self.axes = [
            (edges, _arithmetic(edges, even), np.r_[edges, np.nan])
            for edges, even in ((x_edges, x_even), (v_edges, v_even))
        ]
        nx, nv = x_edges.size - 1, v_edges.size - 1
        self.stride = nv + 2
        table = np.full((nx + 2, nv + 2), outside, dtype=np.int64)
        table[1:-1, 1:-1] = np.arange(nx * nv).reshape(nx, nv)
        self.table = table.reshape(-1)
        self.work = np.empty(size)
        self.flag = np.empty(size, dtype=bool)
        self.index = np.empty(size, dtype=np.int64), np.empty(size, dtype=np.int64)

    def _axis(self, values, edges, arithmetic, upper, out):
        """out[:] = searchsorted(edges, values, side="right") (NaN: 0 or n + 1, outside)."""
        m, n = values.size, edges.size - 1
        work, flag = self.work[:m], self.flag[:m]
        if arithmetic is None:
            out[:] = np.searchsorted(edges, values, side="right")
            return
        scale, offset = arithmetic
        np.multiply(values, scale, out=work)  # (value - e_0) / width - s + 1
        np.add(work, offset, out=work)
        np.fmax(work, 0.0, out=work)  # fmax/fmin: NaN -> 0, below the grid
        np.fmin(work, float(n + 1), out=work)
        # 0 .. n + 1, truncated: the floor of these non-negative values (floor(w) < 0 and
        # 0 <= w < 1 both give 0 after the clamp, as floor then clamp does)
        np.copyto(out, work, casting="unsafe")
        np.take(upper, out, out=work, mode="clip")  # the cell's upper edge: at or above it,
        np.greater_equal(values, work, out=flag)  # one up
        np.add(out, 1, out=out, where=flag)

    def cells(self, x, v, keep=None):
        """The flat cells of the block ``x``, ``v`` (a view of a buffer, shape (m,));
        ``keep`` (bool, shape (m,)): samples where it is False get index ``size`` of the
        table's outside value as well (the caller's dump)."""
        m = x.size
        jx, jv = self.index[0][:m], self.index[1][:m]
        self._axis(x, *self.axes[0], jx)
        self._axis(v, *self.axes[1], jv)
        np.multiply(jx, self.stride, out=jx)
        np.add(jx, jv, out=jx)
        if keep is not None:
            np.logical_not(keep, out=self.flag[:m])
            np.copyto(jx, 0, where=self.flag[:m])  # (0, 0): off the grid
        np.take(self.table, jx, out=jv)
        return jv


def cells(x, v, x_edges, x_even, v_edges, v_even, out) -> None:
    """out[k] = flat cell (ix * n_v + iv) of sample k, -1 outside the grid.

    ``x`` [m] and ``v`` [m/s]: shape (n_samples,); the edges increasing, shapes
    (n_x + 1,) and (n_v + 1,), each with whether it is evenly spaced; ``out`` int64,
    shape (n_samples,).
    """
    binner = _Binner(x_edges, x_even, v_edges, v_even, min(BLOCK, x.size))
    for lo in range(0, x.size, BLOCK):
        hi = min(lo + BLOCK, x.size)
        out[lo:hi] = binner.cells(x[lo:hi], v[lo:hi])


def masked_range(x, v, mask) -> tuple:
    """(min x, max x, min v, max v, count) over the samples where ``mask`` (all: size 0).

    ``x`` and ``v``: shape (n_samples,); (inf, -inf, inf, -inf, 0) when none is selected;
    the extremes propagate NaN.
    """
    count = int(np.count_nonzero(mask)) if mask.size else int(x.size)
    if not count:
        return np.inf, -np.inf, np.inf, -np.inf, 0
    where = mask if mask.size else True  # numpy's reductions skip the other samples
    return (
        float(np.min(x, where=where, initial=np.inf)),
        float(np.max(x, where=where, initial=-np.inf)),
        float(np.min(v, where=where, initial=np.inf)),
        float(np.max(v, where=where, initial=-np.inf)),
        count,
    )


def masked_squares(values, mask) -> tuple:
    """(sum of values[k]^2, count) over the samples where ``mask`` (both shape (n,))."""
    total = 0.0
    count = 0
    for lo in range(0, values.size, BLOCK):
        chosen = values[lo : lo + BLOCK][mask[lo : lo + BLOCK]]
        total += float(np.dot(chosen, chosen))
        count += chosen.size
    return total, count


def cell_sums(x, v, force, mask, x_edges, x_even, v_edges, v_even, count, total, squares) -> None:
    """Add each sample's count, F_T and F_T^2 to its cell (flat arrays of n_x * n_v).

    ``x`` [m], ``v`` [m/s], ``force`` [N] and ``mask``: shape (n_samples,); samples
    outside the grid, or where ``mask`` is False (size 0: every sample), are left out.
    ``count`` (int64), ``total`` [N] and ``squares`` [N^2] are added to in place.
    """
    size = count.size
    binner = _Binner(x_edges, x_even, v_edges, v_even, min(BLOCK, x.size), outside=size)
    squared = np.empty(min(BLOCK, x.size))
    for lo in range(0, x.size, BLOCK):
        hi = min(lo + BLOCK, x.size)
        flat = binner.cells(x[lo:hi], v[lo:hi], mask[lo:hi] if mask.size else None)
        values = force[lo:hi]
        np.multiply(values, values, out=squared[: hi - lo])
        # bin ``size``: the samples off the grid or masked out
        count += np.bincount(flat, minlength=size + 1)[:size]
        total += np.bincount(flat, weights=values, minlength=size + 1)[:size]
        squares += np.bincount(flat, weights=squared[: hi - lo], minlength=size + 1)[:size]
