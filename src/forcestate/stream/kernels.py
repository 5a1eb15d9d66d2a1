"""Compiled (numba) kernels of the fit and map passes (:mod:`forcestate.stream`).

The term bases (the registry's compiled forms, :mod:`forcestate.term_kernels`, keyed by
``TERM_CODES``: every pointwise term but the memory state), F_T and the velocity extent,
the normal-equation accumulation and the fused map/residual pass; the observer recursion
is in :mod:`forcestate.stream.observer_kernels`.  All kernels release the GIL (``nogil``)
and are cached on disk.

Where the time goes, and what is done about it (1e6 samples, one thread, about 23 ms
in all with the filter): the inner loops are written so that LLVM vectorizes them.
Dot products are reassociated (``fastmath`` ``reassoc``/``contract``) and called, not
inlined, which loses the vectorization; the map's cell index is a branch-free guess
from the uniform spacing, settled against the edges only for rows within a rounding
bound of an edge (:func:`_cells`).  The row gather and the extremes stay branchy: used
rows come in long runs, so the branches are predicted, and the branch-free forms
measured slower.
"""

from __future__ import annotations

import numba
import numpy as np

from forcestate.term_kernels import POINTWISE, POWER_BITS, basis_value, kernel_code
from forcestate.terms import Form, get_term

_BLOCK = 2048  # rows per partial sum of the normal equations

# the streamed terms and their codes, from the registry (a memory state is not streamed)
TERM_CODES = {
    name: kernel_code(name) for name in POINTWISE if get_term(name).form != Form.MEMORY_STATE
}
_POWER_MASK = (1 << POWER_BITS) - 1
_X_POWER, _V_POWER, _SIGN = int(Form.X_POWER), int(Form.V_POWER), int(Form.SIGN)


# ----------------------------------------------------------------------------- kernels
@numba.njit(cache=True, nogil=True, inline="always")
def _sign(v):
    return 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)


@numba.njit(cache=True, nogil=True)
def basis_rows(x, v, codes, x_db, v_s):
    """Design columns of the coded terms, shape (n, n_terms) (for the cross-check)."""
    out = np.empty((x.size, codes.size))
    for k in range(x.size):
        for j in range(codes.size):
            out[k, j] = basis_value(codes[j], x[k], v[k], 0.0, x_db, v_s, _sign(v[k]))
    return out


@numba.njit(cache=True, nogil=True)
def _column(code, xs, vs, m, x_db, v_s, out):
    """out[:m] = basis ``code`` of rows xs[:m], vs[:m] (one branch per column, not per row)."""
    form = code >> POWER_BITS
    if form == _X_POWER or form == _V_POWER:
        base = xs if form == _X_POWER else vs
        power = code & _POWER_MASK
        if power == 1:
            for k in range(m):
                out[k] = base[k]
        elif power == 2:
            for k in range(m):
                out[k] = base[k] * base[k]
        elif power == 3:
            for k in range(m):
                b = base[k]
                out[k] = (b * b) * b
        else:
            for k in range(m):
                value = base[k]
                for _ in range(power - 1):
                    value *= base[k]
                out[k] = value
    elif form == _SIGN:
        for k in range(m):
            out[k] = _sign(vs[k])
    else:
        for k in range(m):
            out[k] = basis_value(code, xs[k], vs[k], 0.0, x_db, v_s, _sign(vs[k]))


@numba.njit(cache=True, nogil=True)
def _gather(states, ft, force, start, stop, threshold, xs, vs, ys, fs):
    """Copy the used rows (|x'| >= threshold) of start:stop into xs, vs, ys; returns their count.

    With ``force`` not empty, its values of the same rows go into fs.
    """
    with_force = force.size > 0
    m = 0
    for k in range(start, stop):
        v = states[k, 1]
        if abs(v) < threshold:
            continue
        xs[m], vs[m], ys[m] = states[k, 0], v, ft[k]
        if with_force:
            fs[m] = force[k]
        m += 1
    return m


@numba.njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def _dot(a, b, m):
    """sum a[:m] * b[:m], reassociated into vector partial sums (a numba-inlined copy
    loses the vectorization, so it stays a call)."""
    total = 0.0
    for k in range(m):
        total += a[k] * b[k]
    return total


@numba.njit(cache=True, nogil=True)
def _normal_equations(
    states, ft, force, first, threshold, codes, x_db, v_s, gram, cross, sums, inertia
):
    """Add the used rows of a chunk to G, A^T y; sums = [n, sum y, xmin, xmax, vmin, vmax].

    Rows are gathered in blocks of ``_BLOCK``; each block's design is built column by
    column and its partial G and A^T y (vectorized dot products) are added to the
    totals; ``inertia`` gets [A^T (F - F_T), sum (F - F_T)^2, sum F^2, sum x^2, sum x'^2]
    of the used rows, with ``force`` the chunk's applied force F [N] (F - F_T = M x'':
    the error analysis).
    """
    p = codes.size
    xs, vs, ys = np.empty(_BLOCK), np.empty(_BLOCK), np.empty(_BLOCK)
    fs, inertial = np.empty(_BLOCK), np.empty(_BLOCK)
    design = np.empty((p, _BLOCK))
    count, total = 0, 0.0
    x_lo, x_hi, v_lo, v_hi = sums[2], sums[3], sums[4], sums[5]
    for start in range(first, ft.size, _BLOCK):
        stop = min(start + _BLOCK, ft.size)
        m = _gather(states, ft, force, start, stop, threshold, xs, vs, ys, fs)
        if m == 0:
            continue
        for j in range(p):
            _column(codes[j], xs, vs, m, x_db, v_s, design[j])
        for i in range(p):
            di = design[i]
            cross[i] += _dot(di, ys, m)
            for j in range(i + 1):
                gram[i, j] += _dot(di, design[j], m)
        for k in range(m):
            inertial[k] = fs[k] - ys[k]
        for j in range(p):
            inertia[j] += _dot(design[j], inertial, m)
        inertia[p] += _dot(inertial, inertial, m)
        inertia[p + 1] += _dot(fs, fs, m)
        inertia[p + 2] += _dot(xs, xs, m)
        inertia[p + 3] += _dot(vs, vs, m)
        t0, t1 = 0.0, 0.0
        for k in range(0, m - 1, 2):
            t0 += ys[k]
            t1 += ys[k + 1]
        if m % 2:
            t0 += ys[m - 1]
        total += t0 + t1
        for k in range(m):  # min/max by branches (as Python's; rarely taken, so predicted)
            x, v = xs[k], vs[k]
            if x < x_lo:
                x_lo = x
            if x > x_hi:
                x_hi = x
            if v < v_lo:
                v_lo = v
            if v > v_hi:
                v_hi = v
        count += m
    sums[0] += count
    sums[1] += total
    sums[2], sums[3], sums[4], sums[5] = x_lo, x_hi, v_lo, v_hi


@numba.njit(cache=True, nogil=True, inline="always")
def _fix(value, edges, g, n):
    # from a guess g in [-1, n]: the largest i with edges[i] <= value, as
    # searchsorted(side="right") - 1 (-1 below edges[0])
    while g >= 0 and edges[g] > value:
        g -= 1
    while g < n and edges[g + 1] <= value:
        g += 1
    return g


def _guess_tolerance(edges) -> float:
    """Bin-unit distance from an edge beyond which the uniform-spacing guess is exact.

    Rounding in (value - e_0) n / (e_n - e_0) and in the linspace edges is a few ulps of
    max(n, max |e| n / (e_n - e_0)) bin units; 64 ulps bounds it with a wide margin.
    """
    n = edges.size - 1
    return (
        64.0
        * np.finfo(float).eps
        * (n + max(abs(edges[0]), abs(edges[n])) * n / (edges[n] - edges[0]))
    )


@numba.njit(cache=True, nogil=True)
def _cells(xs, vs, m, x_edges, v_edges, tolerance, index, flag):
    """index[:m] = flat cell of each row (-1 outside): the rule of :func:`forcemap.cell_index`.

    A branch-free loop (it vectorizes) guesses each bin from the uniform spacing and flags
    the rows within ``tolerance`` bin units of an edge or of the grid's border; only
    those are settled against the edges themselves.
    """
    nx, nv = x_edges.size - 1, v_edges.size - 1
    x0, v0 = x_edges[0], v_edges[0]
    x_inv = nx / (x_edges[nx] - x0)
    v_inv = nv / (v_edges[nv] - v0)
    low, high = tolerance, 1.0 - tolerance
    flagged = 0
    for k in range(m):
        tx = min(max((xs[k] - x0) * x_inv, -1.0), nx)
        tv = min(max((vs[k] - v0) * v_inv, -1.0), nv)
        gx, gv = int(tx), int(tv)
        fx, fv = tx - gx, tv - gv
        near = (fx < low) | (fx > high) | (fv < low) | (fv > high)
        outside = (tx < low) | (tx > nx - low) | (tv < low) | (tv > nv - low)
        index[k] = gx * nv + gv
        flag[k] = near | outside
        flagged += near | outside
    if flagged:
        for k in range(m):
            if flag[k]:
                gx = int(min(max((xs[k] - x0) * x_inv, -1.0), nx))
                gv = int(min(max((vs[k] - v0) * v_inv, -1.0), nv))
                ix, iv = _fix(xs[k], x_edges, gx, nx), _fix(vs[k], v_edges, gv, nv)
                index[k] = ix * nv + iv if (0 <= ix < nx and 0 <= iv < nv) else -1


@numba.njit(cache=True, nogil=True)
def _map_and_residual(
    states,
    ft,
    first,
    threshold,
    codes,
    x_db,
    v_s,
    coef,
    mean,
    x_edges,
    v_edges,
    tolerance,
    cells,
    resid,
):
    """Map sums, per-cell column sums and residual sums of a chunk's used rows.

    cells: (n_cells, 3 + n_terms) = count, sum F_T, sum F_T^2, column sums (the column
    sums only when cells has those columns, i.e. for a fit on the map);
    resid: (3 + n_terms [+ n_terms^2],) = sum r^2, sum (y - mean)^2, sum y^2, A^T r
    [and the lower triangle of A^T A, row-major, when resid has room for it: the batch
    statistics of the streamed uncertainty].
    """
    p = codes.size
    column_sums = cells.shape[1] > 3
    with_gram = resid.size >= 3 + p + p * p
    index, flag = np.empty(_BLOCK, np.int64), np.empty(_BLOCK, np.bool_)
    no_force = np.empty(0)
    xs, vs, ys, rs = np.empty(_BLOCK), np.empty(_BLOCK), np.empty(_BLOCK), np.empty(_BLOCK)
    centred = np.empty(_BLOCK)
    design = np.empty((p, _BLOCK))
    a_r = np.zeros(p)
    rr, ss, yy = 0.0, 0.0, 0.0
    for start in range(first, ft.size, _BLOCK):
        stop = min(start + _BLOCK, ft.size)
        m = _gather(states, ft, no_force, start, stop, threshold, xs, vs, ys, ys)
        if m == 0:
            continue
        for k in range(m):
            rs[k] = ys[k]
            centred[k] = ys[k] - mean
        for j in range(p):
            dj = design[j]
            _column(codes[j], xs, vs, m, x_db, v_s, dj)
            cj = coef[j]
            for k in range(m):
                rs[k] -= dj[k] * cj
        for j in range(p):
            a_r[j] += _dot(design[j], rs, m)
            if with_gram:
                for i in range(j, p):
                    resid[3 + p + i * p + j] += _dot(design[i], design[j], m)
        rr += _dot(rs, rs, m)
        ss += _dot(centred, centred, m)
        yy += _dot(ys, ys, m)
        _cells(xs, vs, m, x_edges, v_edges, tolerance, index, flag)
        for k in range(m):
            c = index[k]
            if c < 0:
                continue
            y = ys[k]
            cells[c, 0] += 1.0
            cells[c, 1] += y
            cells[c, 2] += y * y
            if column_sums:
                for j in range(p):
                    cells[c, 3 + j] += design[j, k]
    resid[0] += rr
    resid[1] += ss
    resid[2] += yy
    for j in range(p):
        resid[3 + j] += a_r[j]


@numba.njit(cache=True, nogil=True, inline="always")
def transmitted_value(force, acceleration, mass):
    """F_T = F - M x'' [N] at one sample: :func:`forcestate.forcemap.transmitted_force`."""
    return force - mass * acceleration


@numba.njit(cache=True, nogil=True)
def _transmitted(force, acceleration, states, mass, augmented, out):
    """out = F - M (a_m [+ bias]) [N]; returns whether every value is finite."""
    finite = True
    for k in range(force.size):
        a = acceleration[k] + states[k, 2] if augmented else acceleration[k]
        value = transmitted_value(force[k], a, mass)
        out[k] = value
        if not np.isfinite(value):
            finite = False
    return finite


@numba.njit(cache=True, nogil=True)
def _transmitted_extent(force, acceleration, states, mass, augmented, first, out, extent):
    """:func:`_transmitted` and, over rows from ``first``, extent = [max |x'|, sum bias, rows].

    Returns 0, or 2 when an estimated state is not finite, else 1 when an F_T is not.
    """
    code = 0
    vmax, b0, b1 = 0.0, 0.0, 0.0
    for k in range(force.size):
        bias = states[k, 2] if augmented else 0.0
        value = transmitted_value(force[k], acceleration[k] + bias, mass)
        out[k] = value
        v = states[k, 1]
        if not (np.isfinite(v) and np.isfinite(states[k, 0]) and np.isfinite(bias)):
            code = 2
        elif code == 0 and not np.isfinite(value):
            code = 1
        if k >= first:
            vmax = max(vmax, abs(v))
            if k % 2:
                b1 += bias
            else:
                b0 += bias
    extent[0] = vmax
    extent[1] = b0 + b1
    extent[2] = max(force.size - first, 0) if augmented else 0  # no bias state: no bias rows
    return code
