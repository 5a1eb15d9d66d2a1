"""Zero-phase Butterworth low-pass: ``scipy.signal.butter(..., output="sos")`` and
``scipy.signal.sosfiltfilt`` (odd padding, steady-state initial conditions), without
importing scipy.signal.

Why not scipy.signal itself: importing it costs 0.7-0.9 s of CPU (it loads scipy.stats),
more than the whole fit of a 1e6-sample record with a fitted mass, whose band filter
(:func:`forcestate.fit.problem.band_filter`) is the only user on that path.  The design
is the textbook one (analog Butterworth poles, pre-warped bilinear transform, conjugate
pole pairs as second-order sections, the pole nearest the unit circle last, the gain in
the first section), the filter the direct form II transposed recursion of scipy's
``sosfilt`` in a cached numba kernel; the tests compare both with scipy.signal.
"""

from __future__ import annotations

import cmath
import math
from fractions import Fraction
from typing import NamedTuple

import numpy as np

from forcestate.estimation.smoother_scan import ScanPlan, first_order_scan, scan_plan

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


def _section_modes(section: np.ndarray) -> tuple[float, complex, complex]:
    """(c0, r, p) of one second-order section with a complex-conjugate pole pair:
    H(z) = c0 + r / (1 - p z^-1) + conj(r) / (1 - conj(p) z^-1).

    p is the root of the stored denominator 1 + a1 z^-1 + a2 z^-2 (the filter scipy runs,
    not the design's exact pole): Re p = -a1 / 2 is exact, and the discriminant
    a2 - a1^2 / 4 is formed in exact rational arithmetic (near z = 1 it is ~1e-10 against
    terms of 1, so a float would keep only a few digits of Im p).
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
    return direct, residue, pole


def _modal_start(pole: complex, residue: complex, a1: float, state) -> complex:
    """w_{-1} of the modal recursion whose free response equals that of the direct form II
    transposed states ``state`` = (z0, z1): y_0 = z0 and y_1 = z1 - a1 z0.

    The free response is 2 Re(u p^k) with u = r p w_{-1}: Re u = z0 / 2 and
    Im u = (a1 z0 - 2 z1) / (4 Im p), whose numerator (a difference of nearly equal terms
    at a pole near z = 1) is formed exactly.
    """
    z0, z1 = float(state[0]), float(state[1])
    numerator = float(Fraction(a1) * Fraction(z0) - 2 * Fraction(z1))
    free = complex(0.5 * z0, numerator / (4.0 * pole.imag))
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
    carry: ScanPlan  # the block ends' recursion, pole p^BLOCK


def _section_tables(section: np.ndarray, blocks: int) -> _Section:
    """The modal form and block tables of one section (``blocks``: the most blocks a row
    holds).  With w_k = p w_{k-1} + u_k and y_k = c0 u_k + 2 Re(r w_k)
    (:func:`_section_modes`), a block of L samples after the state w gives
    y_j = sum_l h_{j-l} u_l + 2 Re(r p^(j+1) w) (h_0 = c0 + 2 Re r, h_m = 2 Re(r p^m))
    and leaves the state p^L w + sum_l p^(L-1-l) u_l."""
    direct, residue, pole = _section_modes(section)
    exponents = np.arange(BLOCK + 1, dtype=float)
    powers = abs(pole) ** exponents * np.exp(1j * cmath.phase(pole) * exponents)  # p^0..p^L
    response = 2.0 * (residue * powers[:BLOCK]).real
    response[0] += direct
    lag = np.arange(BLOCK)[None, :] - np.arange(BLOCK)[:, None]  # j - l at [l, j]
    toeplitz = np.where(lag >= 0, response[np.maximum(lag, 0)], 0.0)
    added = powers[BLOCK - 1 :: -1][:BLOCK]  # p^(L-1-l)
    ends = np.stack([added.real, added.imag], axis=1)
    weights = 2.0 * residue * powers[1:]
    free = np.stack([weights.real, -weights.imag])
    carry = scan_plan(complex(powers[BLOCK]), limit=blocks + 1)
    a1 = float(section[4] / section[3])
    return _Section(direct, residue, pole, a1, toeplitz, ends, free, carry)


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
    :func:`forcestate.estimation.smoother_scan.first_order_scan` over the block ends."""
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
    ends = np.empty(blocks + 1, dtype=complex)
    for s, (section, state) in enumerate(zip(cascade.sections, zi, strict=True)):
        ends[0] = _modal_start(section.pole, section.residue, section.a1, state * first)
        drive = inputs[:, 2 * s : 2 * s + 2]
        for i, coupling in enumerate(cascade.couplings[s]):
            drive += stacked[:blocks, BLOCK + 2 * i : BLOCK + 2 * i + 2] @ coupling
        first_order_scan(section.carry, drive[:, 0] + 1j * drive[:, 1], ends[0], out=ends[1:])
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
