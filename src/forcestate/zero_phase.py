"""Zero-phase Butterworth low-pass: ``scipy.signal.butter(..., output="sos")`` and
``scipy.signal.sosfiltfilt`` (odd padding, steady-state initial conditions), without
importing scipy.signal.

Why not scipy.signal itself: importing it costs 0.7-0.9 s of CPU (it loads scipy.stats),
more than the whole fit of a 1e6-sample record with a fitted mass, whose band filter
(:func:`forcestate.fit.problem.band_filter`) is the only user on that path.  The design
is the textbook one (analog Butterworth poles, pre-warped bilinear transform, conjugate
pole pairs as second-order sections, the pole nearest the unit circle last, the gain in
the first section).

The filter is scipy's (each section a direct form II transposed recursion, its states
started at ``sosfilt_zi`` times the first value of each pass) computed another way, in
numpy without a compiled loop (numba's import cost 0.3-0.5 CPU-s on this path): each
section in modal form, c0 u + 2 Re(r w) with w_k = p w_{k-1} + u_k, from the poles of
the stored coefficients; the cascade in blocks of ``BLOCK`` samples, one matrix product
per block row ([inputs, entering states] times a Toeplitz-and-response table) and a scan
of the block ends per section (:func:`_block_scan`).  It equals scipy.signal to 1e-12 of
max|x| for f_c >= 5e-3 f_s; below that scipy's own rounding grows as (f_s / f_c)^1.5
(2e-9 of max|x| at the fit's slowest f_c = 10 f_s / 2^21) while this stays within 1e-15
of the same algorithm in double-double arithmetic (the tests check both).
"""

from __future__ import annotations

import cmath
import math
from fractions import Fraction
from typing import NamedTuple

import numpy as np

__all__ = ["butter_lowpass_sos", "padding_length", "sosfilt_zi", "sosfiltfilt"]


def butter_lowpass_sos(order: int, cutoff: float, sample_rate: float) -> np.ndarray:
    """Second-order sections of a digital Butterworth low-pass, shape (order // 2, 6).

    As ``scipy.signal.butter(order, cutoff, fs=sample_rate, output="sos")`` for an even
    ``order``.

    Parameters
    ----------
    order : int
        Filter order (even, >= 2).
    cutoff : float
        -3 dB frequency [Hz], 0 < cutoff < sample_rate / 2.
    sample_rate : float
        fs [Hz].
    """
    if order < 2 or order % 2:
        raise ValueError(f"order must be even and at least 2, got {order}")
    if not 0.0 < cutoff < 0.5 * sample_rate:
        raise ValueError(f"cutoff {cutoff} Hz must lie in (0, fs/2) for fs = {sample_rate} Hz")
    normalized = 2.0 * cutoff / sample_rate  # scipy's Wn (Nyquist = 1), fs = 2 after it
    warped = 4.0 * np.tan(np.pi * normalized / 2.0)
    analog = warped * -np.exp(1j * np.pi * np.arange(-order + 1, order, 2) / (2 * order))
    digital = (4.0 + analog) / (4.0 - analog)
    gain = float(np.real(warped**order * (1.0 / np.prod(4.0 - analog))))
    upper = digital[digital.imag > 0]  # one pole of each conjugate pair
    upper = upper[np.argsort(-np.abs(1.0 - np.abs(upper)), kind="stable")]  # nearest last
    sos = np.zeros((order // 2, 6))
    sos[:, :3] = (1.0, 2.0, 1.0)  # both zeros of every section at z = -1
    sos[:, 3] = 1.0
    sos[:, 4] = -2.0 * upper.real
    sos[:, 5] = upper.real * upper.real + upper.imag * upper.imag
    sos[0, :3] *= gain
    return sos


def sosfilt_zi(sos: np.ndarray) -> np.ndarray:
    """Initial section states of the step response's steady state, shape (n_sections, 2).

    As ``scipy.signal.sosfilt_zi``: each section's ``lfilter_zi`` (the fixed point
    zi = A zi + B of its companion form), scaled by the DC gain of the sections before it.
    """
    zi = np.empty((sos.shape[0], 2))
    scale = 1.0
    for section, (b, a) in enumerate(zip(sos[:, :3], sos[:, 3:], strict=True)):
        b, a = b / a[0], a / a[0]
        companion = np.array([[-a[1], -a[2]], [1.0, 0.0]])
        zi[section] = scale * np.linalg.solve(np.eye(2) - companion.T, b[1:] - a[1:] * b[0])
        scale *= b.sum() / a.sum()
    return zi


def _section_modes(section: np.ndarray) -> tuple[float, complex, complex, complex]:
    """(c0, r, p, log p) of one second-order section with a complex-conjugate pole pair:
    H(z) = c0 + r / (1 - p z^-1) + conj(r) / (1 - conj(p) z^-1).

    p is the root of the stored denominator 1 + a1 z^-1 + a2 z^-2 (the filter scipy runs,
    not the design's exact pole): Re p = -a1 / 2 is exact, and the discriminant
    a2 - a1^2 / 4 is formed in exact rational arithmetic (near z = 1 it is ~1e-10 against
    terms of 1, so a float would keep only a few digits of Im p).  log p (whose powers
    exp(j log p) the blocks use) is 0.5 log1p(a2 - 1) + i arg p, from |p|^2 = a2: a2 - 1 is
    exact near |p| = 1, where log(abs(p)) would keep only eps / (1 - |p|) of the decay rate
    (3e-12 at the fit's slowest poles) and the long recursions would drift by that.
    """
    b0, b1, b2, a0, a1, a2 = (float(value) for value in section)
    b0, b1, b2, a1, a2 = b0 / a0, b1 / a0, b2 / a0, a1 / a0, a2 / a0
    discriminant = float(Fraction(a2) - Fraction(a1) ** 2 / 4)
    if not discriminant > 0.0:
        raise ValueError(
            f"sosfiltfilt runs sections with complex-conjugate poles; a section has "
            f"a1 = {a1}, a2 = {a2}"
        )
    pole = complex(-0.5 * a1, math.sqrt(discriminant))
    direct = b2 / a2
    residue = ((b0 - direct) * pole + (b1 - direct * a1)) / (2j * pole.imag)
    log_pole = complex(0.5 * math.log1p(a2 - 1.0), cmath.phase(pole))
    return direct, residue, pole, log_pole


def _modal_start(pole: complex, residue: complex, a1: float, zi, first: float) -> complex:
    """w_{-1} of the modal recursion whose free response equals that of the direct form II
    transposed states (z0, z1) = ``zi`` * ``first``: y_0 = z0 and y_1 = z1 - a1 z0.

    The free response is 2 Re(u p^k) with u = r p w_{-1}: Re u = z0 / 2 and
    Im u = (a1 z0 - 2 z1) / (4 Im p).  At a pole near z = 1 that numerator is a difference
    of nearly equal terms (~1e-5 of them at the fit's slowest poles), so it is formed in
    exact arithmetic from the exact products zi * first: rounding z0 and z1 apart, as
    scipy's ``zi * x[0]`` does, moves the start off the steady state by eps / (1 - |p|) of
    it, a transient of 1e-12 of max|x| there.
    """
    z0 = Fraction(float(zi[0])) * Fraction(first)
    z1 = Fraction(float(zi[1])) * Fraction(first)
    numerator = float(Fraction(a1) * z0 - 2 * z1)
    free = complex(0.5 * float(z0), numerator / (4.0 * pole.imag))
    return free / (residue * pole)


def padding_length(sos: np.ndarray) -> int:
    """Samples of odd extension at each end, scipy's default: 3 (2 n_sections + 1), less
    the trailing zero coefficients common to numerators and denominators."""
    taps = 2 * sos.shape[0] + 1
    taps -= min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum()))
    return 3 * taps


BLOCK = 32  # samples per block of the blocked cascade (the size of its Toeplitz product)


class _Section(NamedTuple):
    """One section's modal form and block tables (:func:`_section_tables`)."""

    direct: float
    residue: complex
    pole: complex
    a1: float
    toeplitz: np.ndarray  # (BLOCK, BLOCK): y = u @ toeplitz over a block from a zero state
    ends: np.ndarray  # (BLOCK, 2): u @ ends = (Re, Im) of what a block adds to the state
    free: np.ndarray  # (2, BLOCK): (Re w, Im w) @ free = the response to the entering state
    carry: list  # the block ends' recursion, pole p^BLOCK (:func:`_scan_levels`)


def _section_tables(section: np.ndarray, blocks: int) -> _Section:
    """The modal form and block tables of one section (``blocks``: the most blocks a row
    holds).  With w_k = p w_{k-1} + u_k and y_k = c0 u_k + 2 Re(r w_k)
    (:func:`_section_modes`), a block of L samples after the state w gives
    y_j = sum_l h_{j-l} u_l + 2 Re(r p^(j+1) w) (h_0 = c0 + 2 Re r, h_m = 2 Re(r p^m))
    and leaves the state p^L w + sum_l p^(L-1-l) u_l."""
    direct, residue, pole, log_pole = _section_modes(section)
    powers = _pole_powers(log_pole, BLOCK + 1)  # p^0 .. p^L
    response = 2.0 * (residue * powers[:BLOCK]).real
    response[0] += direct
    lag = np.arange(BLOCK)[None, :] - np.arange(BLOCK)[:, None]  # j - l at [l, j]
    toeplitz = np.where(lag >= 0, response[np.maximum(lag, 0)], 0.0)
    added = powers[BLOCK - 1 :: -1][:BLOCK]  # p^(L-1-l)
    ends = np.stack([added.real, added.imag], axis=1)
    weights = 2.0 * residue * powers[1:]
    free = np.stack([weights.real, -weights.imag])
    carry = _scan_levels(BLOCK * log_pole, blocks)
    a1 = float(section[4] / section[3])
    return _Section(direct, residue, pole, a1, toeplitz, ends, free, carry)


def _pole_powers(log_pole: complex, count: int) -> np.ndarray:
    """p^0 .. p^(count - 1) as exp(j log p) (a few ulp each)."""
    return np.exp(np.arange(count, dtype=float) * log_pole)


class _ScanLevel(NamedTuple):
    """One level of :func:`_block_scan`: the pole p, its powers p^1 .. p^L (``rise``) and
    the lower-triangular Toeplitz of p^(j-l) (``toeplitz``, [l, j])."""

    pole: complex
    rise: np.ndarray
    toeplitz: np.ndarray


def _scan_levels(log_pole: complex, size: int) -> list:
    """The levels of :func:`_block_scan` for a run of ``size`` samples, from log p: the
    poles p, p^L, p^(L^2) ... (log p times L, exact for L a power of 2) while the run of
    block ends is longer than one block."""
    levels = []
    while size > BLOCK:
        powers = _pole_powers(log_pole, BLOCK + 1)
        lag = np.arange(BLOCK)[None, :] - np.arange(BLOCK)[:, None]
        toeplitz = np.where(lag >= 0, powers[np.maximum(lag, 0)], 0.0)
        levels.append(_ScanLevel(complex(powers[1]), powers[1:], toeplitz))
        log_pole, size = BLOCK * log_pole, size // BLOCK
    levels.append(_ScanLevel(complex(np.exp(log_pole)), np.empty(0), np.empty((0, 0))))
    return levels


def _block_scan(levels, drive: np.ndarray, start: complex) -> np.ndarray:
    """w_k = p w_{k-1} + d_k (complex) from w_{-1} = ``start``, returned as (N + 1,) with
    w_{-1} first.

    In blocks of L: a block's zero-start states are its inputs times the Toeplitz of
    p^(j-l), the state entering each block the same scan of the block ends with the pole
    p^L (the next level), added as p^(j+1) times it; the last level (at most L values) runs
    as a loop.  Every factor has |p^m| <= 1, so no partial sum outgrows the states, and
    the poles of the levels come from log p times L (see :func:`_section_modes`).  Not
    :func:`forcestate.estimation.smoother_scan.first_order_scan`: its cumulative sums grow
    to 1e3 times the state and it takes log|p| from abs(p); in its place the filter at the
    fit's slowest poles (f_c = 10 f_s / 2^21) was 2.9e-13 of max|x| off the double-double
    run of scipy's algorithm, against 8e-16 with this scan (1e-15 at every cut-off tested).
    """
    level, deeper = levels[0], levels[1:]
    out = np.empty(drive.size + 1, dtype=complex)
    out[0] = start
    if not deeper:
        state = start
        for k, value in enumerate(drive):
            state = level.pole * state + value
            out[k + 1] = state
        return out
    blocks = drive.size // BLOCK
    full = blocks * BLOCK
    states = out[1 : full + 1].reshape(blocks, BLOCK)
    np.matmul(drive[:full].reshape(blocks, BLOCK), level.toeplitz, out=states)
    entering = _block_scan(deeper, states[:, -1].copy(), start)
    states += entering[:-1, None] * level.rise
    if full < drive.size:
        tail = drive.size - full
        out[full + 1 :] = drive[full:] @ level.toeplitz[:tail, :tail]
        out[full + 1 :] += entering[-1] * level.rise[:tail]
    return out


class _Cascade(NamedTuple):
    """The block tables of the whole cascade (:func:`_cascade_tables`), S sections."""

    sections: list  # of _Section
    drives: np.ndarray  # (BLOCK, 2 S): u @ drives = each mode's block-end input from u
    couplings: list  # couplings[s][i] (2, 2): mode i's entering state into mode s's input
    output: np.ndarray  # (BLOCK + 2 S, BLOCK): [u, states] @ output = the cascade's output


def _cascade_tables(sos: np.ndarray, blocks: int) -> _Cascade:
    """Compose the sections' block maps: section s sees y_{s-1} = u @ T + sum_i W_i @ G_i
    (T, G_i the cascade so far), so its block-end input is y_{s-1} @ V_s and its output
    y_{s-1} @ T_s + W_s @ F_s (W_i = (Re, Im) of mode i's entering states)."""
    sections = [_section_tables(section, blocks) for section in sos]
    toeplitz = np.eye(BLOCK)
    free: list = []
    drives, couplings = [], []
    for section in sections:
        drives.append(toeplitz @ section.ends)
        couplings.append([g @ section.ends for g in free])
        toeplitz = toeplitz @ section.toeplitz
        free = [g @ section.toeplitz for g in free] + [section.free]
    output = np.concatenate([toeplitz, *free])
    return _Cascade(sections, np.concatenate(drives, axis=1), couplings, output)


def _sosfilt_row(cascade: _Cascade, row: np.ndarray, zi: np.ndarray, out: np.ndarray) -> None:
    """scipy's ``sosfilt`` of the contiguous ``row`` (N,) into ``out`` (N,) from the section
    states ``zi`` (n_sections, 2) times the row's first value: the samples in blocks of
    ``BLOCK`` (:func:`_cascade_tables`), each mode's state entering each block by
    :func:`_block_scan` over the block ends."""
    size = row.size
    blocks = size // BLOCK
    full = blocks * BLOCK
    first = float(row[0])
    modes = len(cascade.sections)
    stacked = np.empty((blocks + 1, BLOCK + 2 * modes))  # [u, W_1 .. W_S] per block
    stacked[:blocks, :BLOCK] = row[:full].reshape(blocks, BLOCK)
    stacked[blocks, :] = 0.0
    stacked[blocks, : size - full] = row[full:]
    inputs = stacked[:blocks, :BLOCK] @ cascade.drives
    for s, (section, state) in enumerate(zip(cascade.sections, zi, strict=True)):
        start = _modal_start(section.pole, section.residue, section.a1, state, first)
        drive = inputs[:, 2 * s : 2 * s + 2]
        for i, coupling in enumerate(cascade.couplings[s]):
            drive += stacked[:blocks, BLOCK + 2 * i : BLOCK + 2 * i + 2] @ coupling
        ends = _block_scan(section.carry, drive[:, 0] + 1j * drive[:, 1], start)
        stacked[:, BLOCK + 2 * s] = ends.real
        stacked[:, BLOCK + 2 * s + 1] = ends.imag
    filtered = stacked @ cascade.output
    out[:full] = filtered[:blocks].ravel()
    out[full:] = filtered[blocks, : size - full]


def sosfiltfilt(sos: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Forward-backward filter of ``values`` along axis 0: ``scipy.signal.sosfiltfilt(sos,
    values, axis=0)`` with its defaults (odd extension of :func:`padding_length` samples,
    initial states from :func:`sosfilt_zi` times the first value of each pass).

    Each section runs in modal form (:func:`_section_modes`), its direct-form states mapped
    exactly (:func:`_modal_start`); the tests compare the result with scipy.signal and
    with the direct form II transposed loop this replaced (a numba kernel, whose import
    cost 0.3-0.5 CPU-s on the path of a fitted mass).

    Parameters
    ----------
    sos : ndarray, shape (n_sections, 6)
        Second-order sections (:func:`butter_lowpass_sos`), each with a complex-conjugate
        pole pair.
    values : ndarray, shape (n_samples,) or (n_samples, n_columns)
        Signals [any unit], more than :func:`padding_length` samples.

    Returns
    -------
    ndarray, the shape of ``values``
        A new array.
    """
    values = np.asarray(values, dtype=float)
    pad = padding_length(sos)
    n = values.shape[0]
    if n <= pad:
        raise ValueError(f"a zero-phase filter needs more than {pad} samples, got {n}")
    block = values.reshape(n, -1)
    extended = np.empty((block.shape[1], n + 2 * pad))  # one contiguous row per column
    extended[:, pad : pad + n] = block.T
    extended[:, :pad] = (2.0 * block[0] - block[pad:0:-1]).T
    extended[:, pad + n :] = (2.0 * block[-1] - block[-2 : -(pad + 2) : -1]).T
    sos = np.asarray(sos, dtype=float)
    zi = sosfilt_zi(sos)
    cascade = _cascade_tables(sos, extended.shape[1] // BLOCK)
    backward = np.empty(extended.shape[1])
    for row in extended:
        _sosfilt_row(cascade, row, zi, row)
        backward[...] = row[::-1]
        _sosfilt_row(cascade, backward, zi, backward)
        row[...] = backward[::-1]
    return np.ascontiguousarray(extended[:, pad : pad + n].T).reshape(values.shape)
