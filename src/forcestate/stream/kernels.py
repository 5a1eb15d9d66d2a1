"""Compiled (numba) kernels of the streaming identification (:mod:`forcestate.stream`).

The observer recursion of one chunk with its carried state, the term bases keyed by a
small integer code (``TERM_CODES``), the normal-equation accumulation and the fused
map/residual pass.  All kernels release the GIL (``nogil``) and are cached on disk.
"""

from __future__ import annotations

import numba
import numpy as np

_BLOCK = 2048  # rows per partial sum of the normal equations

TERM_CODES = {"preload": 0, **{f"k{n}": n for n in range(1, 10)}}
TERM_CODES.update({f"b{n}": 9 + n for n in range(1, 10)})
TERM_CODES.update({"k_db": 19, "b_db": 20, "f_f": 21, "g": 22, "f_f_pos": 23})
TERM_CODES.update({"f_f_neg": 24, "f_s": 25})


# ----------------------------------------------------------------------------- kernels
@numba.njit(cache=True, nogil=True)
def _filter_block(u_ext, at_start, at_end, num, den, ad, cd, state, out):
    """Run the observer over one chunk from ``state`` (advanced in place) into ``out``.

    ``u_ext`` holds the raw inputs with two samples of either neighbour (shape
    (n_inputs, n + 4)); ``at_start``/``at_end`` say the chunk begins/ends the record,
    where the pre-correction uses the nearest centred second difference.  The
    arithmetic is that of :func:`estimation.observer.run_lti`: one direct-form-II
    transposed filter (``scipy.signal.lfilter``) per input/output pair, summed, plus
    the free response of the initial state until it decays below 1e-17 of its size.
    """
    m, p, nb = num.shape
    nz, n, length = nb - 1, ad.shape[0], u_ext.shape[1] - 4
    free = m * p * nz
    fx = state[free : free + n].copy()
    nxt = np.empty(n)
    for k in range(length):
        for i in range(p):
            out[k, i] = 0.0
        centre = k + 2
        if at_start and k == 0:
            centre = 3
        elif at_end and k == length - 1:
            centre = k + 1
        for j in range(m):
            second = (u_ext[j, centre + 1] - 2.0 * u_ext[j, centre]) + u_ext[j, centre - 1]
            x = u_ext[j, k + 2] - second / 12.0
            for i in range(p):
                z = (j * p + i) * nz
                y = state[z] + num[j, i, 0] * x
                for q in range(nz - 1):
                    state[z + q] = state[z + q + 1] + x * num[j, i, q + 1] - y * den[q + 1]
                state[z + nz - 1] = x * num[j, i, nz] - y * den[nz]
                out[k, i] += y
        if state[free + n + 1] > 0.0:
            for i in range(p):
                acc = 0.0
                for r in range(n):
                    acc += cd[i, r] * fx[r]
                out[k, i] += acc
            size = 0.0
            for i in range(n):
                acc = 0.0
                for r in range(n):
                    acc += ad[i, r] * fx[r]
                nxt[i] = acc
                size = max(size, abs(acc))
            fx[:] = nxt
            if size < 1e-17 * state[free + n]:
                state[free + n + 1] = 0.0
    state[free : free + n] = fx


@numba.njit(cache=True, nogil=True)
def _filter_block_233(u_ext, at_start, at_end, num, den, state, out):
    """:func:`_filter_block` for 2 inputs, 3 outputs and 3 delays, in registers."""
    _filter_233(u_ext[0], u_ext[1], 2, u_ext.shape[1] - 4, at_start, at_end, num, den, state, out)


@numba.njit(cache=True, nogil=True)
def _filter_233(u0, u1, base, length, at_start, at_end, num, den, state, out):
    """The 2-input, 3-output, 3-delay observer on samples base:base + length of u0, u1.

    ``u0``/``u1`` are the two input channels with at least one sample either side of
    the range unless it begins (``at_start``) or ends (``at_end``) the record.
    """
    a1, a2, a3 = den[1], den[2], den[3]
    b = num.reshape(6, 4)
    z = state[:18].copy().reshape(6, 3)
    p00, p01, p02 = z[0, 0], z[0, 1], z[0, 2]
    p10, p11, p12 = z[1, 0], z[1, 1], z[1, 2]
    p20, p21, p22 = z[2, 0], z[2, 1], z[2, 2]
    q00, q01, q02 = z[3, 0], z[3, 1], z[3, 2]
    q10, q11, q12 = z[4, 0], z[4, 1], z[4, 2]
    q20, q21, q22 = z[5, 0], z[5, 1], z[5, 2]
    # coefficients in locals: the stores to out cannot alias them
    b00, b01, b02, b03 = b[0, 0], b[0, 1], b[0, 2], b[0, 3]
    b10, b11, b12, b13 = b[1, 0], b[1, 1], b[1, 2], b[1, 3]
    b20, b21, b22, b23 = b[2, 0], b[2, 1], b[2, 2], b[2, 3]
    b30, b31, b32, b33 = b[3, 0], b[3, 1], b[3, 2], b[3, 3]
    b40, b41, b42, b43 = b[4, 0], b[4, 1], b[4, 2], b[4, 3]
    b50, b51, b52, b53 = b[5, 0], b[5, 1], b[5, 2], b[5, 3]
    xb, wb = np.empty(_BLOCK), np.empty(_BLOCK)
    for k in range(length):
        j = k % _BLOCK
        if j == 0:  # pre-correct the next block of both inputs (a loop that vectorizes)
            _precorrect(u0, u1, base, k, min(k + _BLOCK, length), length, at_start, at_end, xb, wb)
        x, w = xb[j], wb[j]
        y0 = p00 + b00 * x
        p00 = p01 + x * b01 - y0 * a1
        p01 = p02 + x * b02 - y0 * a2
        p02 = x * b03 - y0 * a3
        y1 = p10 + b10 * x
        p10 = p11 + x * b11 - y1 * a1
        p11 = p12 + x * b12 - y1 * a2
        p12 = x * b13 - y1 * a3
        y2 = p20 + b20 * x
        p20 = p21 + x * b21 - y2 * a1
        p21 = p22 + x * b22 - y2 * a2
        p22 = x * b23 - y2 * a3
        e0 = q00 + b30 * w
        q00 = q01 + w * b31 - e0 * a1
        q01 = q02 + w * b32 - e0 * a2
        q02 = w * b33 - e0 * a3
        e1 = q10 + b40 * w
        q10 = q11 + w * b41 - e1 * a1
        q11 = q12 + w * b42 - e1 * a2
        q12 = w * b43 - e1 * a3
        e2 = q20 + b50 * w
        q20 = q21 + w * b51 - e2 * a1
        q21 = q22 + w * b52 - e2 * a2
        q22 = w * b53 - e2 * a3
        out[k, 0] = (0.0 + y0) + e0
        out[k, 1] = (0.0 + y1) + e1
        out[k, 2] = (0.0 + y2) + e2
    values = (p00, p01, p02, p10, p11, p12, p20, p21, p22)
    values2 = (q00, q01, q02, q10, q11, q12, q20, q21, q22)
    for i in range(9):
        state[i] = values[i]
        state[9 + i] = values2[i]


@numba.njit(cache=True, nogil=True, inline="always")
def _corrected(u, i, c):
    return u[i] - ((u[c + 1] - 2.0 * u[c]) + u[c - 1]) / 12.0


@numba.njit(cache=True, nogil=True)
def _precorrect(u0, u1, base, lo, hi, length, at_start, at_end, xb, wb):
    """xb, wb[:hi - lo] = pre-corrected u0, u1 of samples base + lo:base + hi.

    The nearest centred second difference at the record's ends, as in :func:`_filter_233`.
    """
    first = 1 if (at_start and lo == 0) else lo
    last = length - 1 if (at_end and hi == length) else hi
    for k in range(first, last):
        i = base + k
        xb[k - lo] = _corrected(u0, i, i)
        wb[k - lo] = _corrected(u1, i, i)
    if last != hi:
        i = base + length - 1
        xb[last - lo] = _corrected(u0, i, i - 1)
        wb[last - lo] = _corrected(u1, i, i - 1)
    if first != lo:  # after the end's: a one-sample record uses the start's rule
        xb[0] = _corrected(u0, base, base + 1)
        wb[0] = _corrected(u1, base, base + 1)


@numba.njit(cache=True, nogil=True)
def _free_response(ad, cd, state, free, out):
    """Add the initial state's free response to ``out`` while it is active."""
    n = ad.shape[0]
    fx = state[free : free + n].copy()
    nxt = np.empty(n)
    for k in range(out.shape[0]):
        if state[free + n + 1] == 0.0:
            break
        for i in range(cd.shape[0]):
            acc = 0.0
            for r in range(n):
                acc += cd[i, r] * fx[r]
            out[k, i] += acc
        size = 0.0
        for i in range(n):
            acc = 0.0
            for r in range(n):
                acc += ad[i, r] * fx[r]
            nxt[i] = acc
            size = max(size, abs(acc))
        fx[:] = nxt
        if size < 1e-17 * state[free + n]:
            state[free + n + 1] = 0.0
    state[free : free + n] = fx


@numba.njit(cache=True, nogil=True, inline="always")
def _basis(code, x, v, x_db, v_s):
    if code == 0:
        return 1.0
    if code <= 18:
        base = x if code <= 9 else v
        value = base
        for _ in range((code - 1) % 9):
            value *= base
        return value
    sg = 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)
    if code == 19:
        return x - x_db if x > x_db else (x + x_db if x < -x_db else 0.0)
    if code == 20:
        return v if abs(x) > x_db else 0.0
    if code == 21:
        return sg
    if code == 22:
        return abs(x) * sg
    if code == 23:
        return 1.0 if v > 0.0 else 0.0
    if code == 24:
        return -1.0 if v < 0.0 else 0.0
    return sg * np.exp(-((v / v_s) ** 2))


@numba.njit(cache=True, nogil=True)
def _basis_rows(x, v, codes, x_db, v_s):
    """Design columns of the coded terms, shape (n, n_terms) (for the cross-check)."""
    out = np.empty((x.size, codes.size))
    for k in range(x.size):
        for j in range(codes.size):
            out[k, j] = _basis(codes[j], x[k], v[k], x_db, v_s)
    return out


@numba.njit(cache=True, nogil=True)
def _column(code, xs, vs, m, x_db, v_s, out):
    """out[:m] = basis ``code`` of rows xs[:m], vs[:m] (one branch per column, not per row)."""
    if 1 <= code <= 18:
        base = xs if code <= 9 else vs
        power = (code - 1) % 9 + 1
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
    elif code == 21:
        for k in range(m):
            v = vs[k]
            out[k] = 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)
    else:
        for k in range(m):
            out[k] = _basis(code, xs[k], vs[k], x_db, v_s)


@numba.njit(cache=True, nogil=True)
def _gather(states, ft, start, stop, threshold, xs, vs, ys):
    """Copy the used rows (|x'| >= threshold) of start:stop into xs, vs, ys; returns their count."""
    m = 0
    for k in range(start, stop):
        v = states[k, 1]
        if abs(v) < threshold:
            continue
        xs[m], vs[m], ys[m] = states[k, 0], v, ft[k]
        m += 1
    return m


@numba.njit(cache=True, nogil=True, inline="always")
def _dot(a, b, m):
    """sum a[:m] * b[:m] with four independent partial sums (instruction-level parallelism)."""
    s0, s1, s2, s3 = 0.0, 0.0, 0.0, 0.0
    top = m - m % 4
    for k in range(0, top, 4):
        s0 += a[k] * b[k]
        s1 += a[k + 1] * b[k + 1]
        s2 += a[k + 2] * b[k + 2]
        s3 += a[k + 3] * b[k + 3]
    for k in range(top, m):
        s0 += a[k] * b[k]
    return (s0 + s1) + (s2 + s3)


@numba.njit(cache=True, nogil=True)
def _normal_equations(states, ft, first, threshold, codes, x_db, v_s, gram, cross, sums):
    """Add the used rows of a chunk to G, A^T y; sums = [n, sum y, xmin, xmax, vmin, vmax].

    Rows are gathered in blocks of ``_BLOCK``; each block's design is built column by
    column and its partial G and A^T y (four-way split dot products) are added to the
    totals.
    """
    p = codes.size
    xs, vs, ys = np.empty(_BLOCK), np.empty(_BLOCK), np.empty(_BLOCK)
    design = np.empty((p, _BLOCK))
    count, total = 0, 0.0
    x_lo, x_hi, v_lo, v_hi = sums[2], sums[3], sums[4], sums[5]
    for start in range(first, ft.size, _BLOCK):
        m = _gather(states, ft, start, min(start + _BLOCK, ft.size), threshold, xs, vs, ys)
        if m == 0:
            continue
        for j in range(p):
            _column(codes[j], xs, vs, m, x_db, v_s, design[j])
        for i in range(p):
            di = design[i]
            cross[i] += _dot(di, ys, m)
            for j in range(i + 1):
                gram[i, j] += _dot(di, design[j], m)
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
def _cell(value, edges, inverse_width):
    # largest i with edges[i] <= value, as searchsorted(side="right") - 1
    n = edges.size - 1
    if value < edges[0]:
        return -1
    g = min(int((value - edges[0]) * inverse_width), n)
    while g >= 0 and edges[g] > value:
        g -= 1
    while g < n and edges[g + 1] <= value:
        g += 1
    return g


@numba.njit(cache=True, nogil=True)
def _map_and_residual(
    states, ft, first, threshold, codes, x_db, v_s, coef, mean, x_edges, v_edges, cells, resid
):
    """Map sums, per-cell column sums and residual sums of a chunk's used rows.

    cells: (n_cells, 3 + n_terms) = count, sum F_T, sum F_T^2, column sums (the column
    sums only when cells has those columns, i.e. for a fit on the map);
    resid: (3 + n_terms,) = sum r^2, sum (y - mean)^2, sum y^2, A^T r.
    """
    p = codes.size
    column_sums = cells.shape[1] > 3
    nx, nv = x_edges.size - 1, v_edges.size - 1
    x_inv = nx / (x_edges[nx] - x_edges[0])
    v_inv = nv / (v_edges[nv] - v_edges[0])
    xs, vs, ys, rs = np.empty(_BLOCK), np.empty(_BLOCK), np.empty(_BLOCK), np.empty(_BLOCK)
    centred = np.empty(_BLOCK)
    design = np.empty((p, _BLOCK))
    a_r = np.zeros(p)
    rr, ss, yy = 0.0, 0.0, 0.0
    for start in range(first, ft.size, _BLOCK):
        m = _gather(states, ft, start, min(start + _BLOCK, ft.size), threshold, xs, vs, ys)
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
        rr += _dot(rs, rs, m)
        ss += _dot(centred, centred, m)
        yy += _dot(ys, ys, m)
        for k in range(m):
            ix, iv = _cell(xs[k], x_edges, x_inv), _cell(vs[k], v_edges, v_inv)
            if ix < 0 or ix >= nx or iv < 0 or iv >= nv:
                continue
            c = ix * nv + iv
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


@numba.njit(cache=True, nogil=True)
def _transmitted(force, acceleration, states, mass, augmented, out):
    """out = F - M (a_m [+ bias]) [N]; returns whether every value is finite."""
    finite = True
    for k in range(force.size):
        a = acceleration[k] + states[k, 2] if augmented else acceleration[k]
        value = force[k] - mass * a
        out[k] = value
        if not np.isfinite(value):
            finite = False
    return finite


@numba.njit(cache=True, nogil=True)
def _delay_correction(den, delays, out):
    """Add the zero-input response of the summed filter delays to ``out`` (in place).

    ``delays`` (n_outputs, n_delays) holds, per output, the delays of its input/output
    pairs summed: the difference between a span's true start state and the zero state
    it was run from.  The response is added until it decays below 1e-17 of its start
    size (as :func:`_free_response`); ``delays`` is advanced in place.
    """
    p, nz = delays.shape
    size0 = 0.0
    for i in range(p):
        for q in range(nz):
            size0 = max(size0, abs(delays[i, q]))
    if size0 == 0.0:
        return
    for k in range(out.shape[0]):
        size = 0.0
        for i in range(p):
            y = delays[i, 0]
            out[k, i] += y
            for q in range(nz - 1):
                delays[i, q] = delays[i, q + 1] - y * den[q + 1]
                size = max(size, abs(delays[i, q]))
            delays[i, nz - 1] = -y * den[nz]
            size = max(size, abs(delays[i, nz - 1]))
        if size < 1e-17 * size0:
            return


@numba.njit(cache=True, nogil=True)
def _transmitted_extent(force, acceleration, states, mass, augmented, first, out, extent):
    """:func:`_transmitted` and, over rows from ``first``, extent = [max |x'|, sum bias, rows].

    Returns 0, or 2 when an estimated state is not finite, else 1 when an F_T is not.
    """
    code = 0
    vmax, b0, b1 = 0.0, 0.0, 0.0
    for k in range(force.size):
        bias = states[k, 2] if augmented else 0.0
        value = force[k] - mass * (acceleration[k] + bias)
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
    extent[2] = max(force.size - first, 0)
    return code
