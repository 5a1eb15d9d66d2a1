"""Compiled (numba) observer recursion of the streaming identification.

One chunk of the estimation filter with its carried state (:func:`_filter_block` for
any number of inputs and outputs, :func:`_filter_233` for the usual two inputs and
three outputs), the free response of the initial state and the delay correction that
carries the state across spans computed in parallel.  All kernels release the GIL
(``nogil``) and are cached on disk.

The two-input observer is a four-tap FIR per output (vectorized) followed by one
third-order all-pole recursion with the previous output last on the critical path,
not six scalar direct-form-II sections (5 ms instead of 11 ms for 1e6 samples); loops
run from 0 on views, since a loop from a variable start or with negative indices does
not vectorize.
"""

from __future__ import annotations

import numba
import numpy as np

from forcestate.stream.kernels import _BLOCK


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
    nz, length = nb - 1, u_ext.shape[1] - 4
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
    _free_response(ad, cd, state, m * p * nz, out)


@numba.njit(cache=True, nogil=True)
def _filter_block_233(u_ext, at_start, at_end, num, den, state, out):
    """:func:`_filter_block` for 2 inputs, 3 outputs and 3 delays, in registers."""
    _filter_233(u_ext[0], u_ext[1], 2, u_ext.shape[1] - 4, at_start, at_end, num, den, state, out)


@numba.njit(cache=True, nogil=True)
def _filter_233(u0, u1, base, length, at_start, at_end, num, den, state, out):
    """The 2-input, 3-output, 3-delay observer on samples base:base + length of u0, u1.

    ``u0``/``u1`` are the two input channels with at least one sample either side of
    the range unless it begins (``at_start``) or ends (``at_end``) the record.

    The six input/output pairs share the denominator, so each output is one
    two-input filter: a four-tap FIR of the pre-corrected inputs (a loop that
    vectorizes) followed by the third-order all-pole recursion.  The first three
    samples run the direct-form-II-transposed recursion from the carried delays; the
    delays after the last sample are rebuilt from the last three inputs and outputs.
    Only each output's delays summed over the inputs matter, so they are returned in
    the first input's slots (the second input's are zero).  Equal to :func:`_filter_block`
    up to rounding (``tests/test_stream.py``).
    """
    a1, a2, a3 = den[1], den[2], den[3]
    delays = np.empty((3, 3))  # per output, summed over the two inputs
    for i in range(3):
        for q in range(3):
            delays[i, q] = state[i * 3 + q] + state[9 + i * 3 + q]
    xb, wb = np.empty(_BLOCK + 3), np.empty(_BLOCK + 3)  # three samples of history first
    fir = np.empty((3, _BLOCK))
    history = np.zeros((3, 3))  # history[i, d]: output i, d + 1 samples before
    xb[:3] = 0.0
    wb[:3] = 0.0
    head = min(3, length)
    for lo in range(0, length, _BLOCK):
        hi = min(lo + _BLOCK, length)
        if lo > 0:
            for d in range(3):  # (element by element: a slice copy would check overlap)
                xb[d] = xb[_BLOCK + d]
                wb[d] = wb[_BLOCK + d]
        _precorrect(u0, u1, base, lo, hi, length, at_start, at_end, xb[3:], wb[3:])
        first = 0
        if lo == 0:
            for k in range(head):
                x, w = xb[3 + k], wb[3 + k]
                for i in range(3):
                    y = delays[i, 0] + (num[0, i, 0] * x + num[1, i, 0] * w)
                    for q in range(2):
                        step = x * num[0, i, q + 1] + w * num[1, i, q + 1]
                        delays[i, q] = delays[i, q + 1] + step - y * den[q + 1]
                    delays[i, 2] = (x * num[0, i, 3] + w * num[1, i, 3]) - y * den[3]
                    out[k, i] = y
                    for d in range(2, 0, -1):
                        history[i, d] = history[i, d - 1]
                    history[i, 0] = y
            first = head
        # on views from the first new sample: loops from 0 vectorize, from a variable do not
        _fir_233(xb[first:], wb[first:], num, hi - lo - first, fir)
        _poles_3(fir, hi - lo - first, a1, a2, a3, history, out[lo + first : hi])
    if length > 3:  # delays after the last sample from the last three inputs and outputs
        last = 3 + (length - 1) % _BLOCK  # the last sample's place in xb, wb
        for i in range(3):
            for q in range(3):
                acc = 0.0
                for r in range(q + 1, 4):
                    back = r - q - 1
                    step = num[0, i, r] * xb[last - back] + num[1, i, r] * wb[last - back]
                    acc += step - den[r] * history[i, back]
                delays[i, q] = acc
    for i in range(3):
        for q in range(3):
            state[i * 3 + q] = delays[i, q]
            state[9 + i * 3 + q] = 0.0


@numba.njit(cache=True, nogil=True, fastmath={"contract"})
def _fir_233(xb, wb, num, m, fir):
    """fir[i, j] = sum_r num[0, i, r] xb[j + 3 - r] + num[1, i, r] wb[j + 3 - r], j < m."""
    for i in range(3):
        b0, b1, b2, b3 = num[0, i, 0], num[0, i, 1], num[0, i, 2], num[0, i, 3]
        c0, c1, c2, c3 = num[1, i, 0], num[1, i, 1], num[1, i, 2], num[1, i, 3]
        row = fir[i]
        x0, x1, x2, x3 = xb[3:], xb[2:], xb[1:], xb[:]
        w0, w1, w2, w3 = wb[3:], wb[2:], wb[1:], wb[:]
        for j in range(m):
            row[j] = ((b0 * x0[j] + b1 * x1[j]) + (b2 * x2[j] + b3 * x3[j])) + (
                (c0 * w0[j] + c1 * w1[j]) + (c2 * w2[j] + c3 * w3[j])
            )


@numba.njit(cache=True, nogil=True, fastmath={"contract"})
def _poles_3(fir, m, a1, a2, a3, history, out):
    """out[j, i] = fir[i, j] - a1 y[j-1] - a2 y[j-2] - a3 y[j-3], j < m (history advanced)."""
    y01, y02, y03 = history[0, 0], history[0, 1], history[0, 2]
    y11, y12, y13 = history[1, 0], history[1, 1], history[1, 2]
    y21, y22, y23 = history[2, 0], history[2, 1], history[2, 2]
    f0, f1, f2 = fir[0], fir[1], fir[2]
    for j in range(m):
        # the previous output last: one multiply-add on the recursion's critical path
        y0 = ((f0[j] - a3 * y03) - a2 * y02) - a1 * y01
        y1 = ((f1[j] - a3 * y13) - a2 * y12) - a1 * y11
        y2 = ((f2[j] - a3 * y23) - a2 * y22) - a1 * y21
        y03, y02, y01 = y02, y01, y0
        y13, y12, y11 = y12, y11, y1
        y23, y22, y21 = y22, y21, y2
        out[j, 0] = y0
        out[j, 1] = y1
        out[j, 2] = y2
    history[0, 0], history[0, 1], history[0, 2] = y01, y02, y03
    history[1, 0], history[1, 1], history[1, 2] = y11, y12, y13
    history[2, 0], history[2, 1], history[2, 2] = y21, y22, y23


@numba.njit(cache=True, nogil=True, inline="always")
def _corrected(u, i, c):
    return u[i] - ((u[c + 1] - 2.0 * u[c]) + u[c - 1]) / 12.0


@numba.njit(cache=True, nogil=True)
def _precorrect_run(view, out):
    """out[k] = view[k + 1] - (second difference at k + 1) / 12 (no negative index: vectorizes)."""
    for k in range(out.size):
        out[k] = view[k + 1] - ((view[k + 2] - 2.0 * view[k + 1]) + view[k]) / 12.0


@numba.njit(cache=True, nogil=True)
def _precorrect(u0, u1, base, lo, hi, length, at_start, at_end, xb, wb):
    """xb, wb[:hi - lo] = pre-corrected u0, u1 of samples base + lo:base + hi.

    The nearest centred second difference at the record's ends, as in :func:`_filter_233`.
    """
    first = 1 if (at_start and lo == 0) else lo
    last = length - 1 if (at_end and hi == length) else hi
    if last > first:
        _precorrect_run(u0[base + first - 1 : base + last + 1], xb[first - lo : last - lo])
        _precorrect_run(u1[base + first - 1 : base + last + 1], wb[first - lo : last - lo])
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


def carried_starts(form, bounds, start_state, zero_ends) -> list:
    """True start states of consecutive sample ranges run in parallel from the zero state.

    The state after range i is the start state carried across it at zero input (the
    delays by the direct-form-II-transposed transition, the free response while it is
    active) plus the end delays ``zero_ends[i]`` of range i's zero-state run; the first
    range starts from ``start_state``.

    Parameters
    ----------
    form : FilterForm
        The observer's transfer-function form.
    bounds : sequence of (int, int)
        The ranges start:stop, in order.
    start_state : ndarray
        The carried state at the first range's start.
    zero_ends : sequence of ndarray
        Per range, the state (or its delays) at the end of its zero-state run.

    Returns
    -------
    list of ndarray
        The start state of every range and the state after the last, len(bounds) + 1.
    """
    nz = form.den.size - 1
    transition = np.zeros((nz, nz))  # z_{k+1} = T z_k of one filter at zero input
    transition[:-1, 1:] = np.eye(nz - 1)
    transition[:, 0] -= form.den[1:]
    starts = [np.array(start_state, dtype=float)]
    for (start, stop), zero_end in zip(bounds, zero_ends, strict=True):
        current = starts[-1]
        power = np.linalg.matrix_power(transition, stop - start)
        delays = current[: form.n_delays].reshape(-1, nz) @ power.T
        nxt = current.copy()
        nxt[: form.n_delays] = (delays + zero_end[: form.n_delays].reshape(-1, nz)).ravel()
        if nxt[form.n_delays + form.ad.shape[0] + 1] > 0.0:  # advance it across the range
            scratch = np.zeros((stop - start, form.cd.shape[0]))
            _free_response(form.ad, form.cd, nxt, form.n_delays, scratch)
        starts.append(nxt)
    return starts
