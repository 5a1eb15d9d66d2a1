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

import numba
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


@numba.njit(cache=True, nogil=True)
def _sosfilt_columns(sos, values, zi, backward):  # pragma: no cover - compiled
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


def padding_length(sos: np.ndarray) -> int:
    """Samples of odd extension at each end, scipy's default: 3 (2 n_sections + 1), less
    the trailing zero coefficients common to numerators and denominators."""
    taps = 2 * sos.shape[0] + 1
    taps -= min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum()))
    return 3 * taps


def sosfiltfilt(sos: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Forward-backward filter of ``values`` along axis 0: ``scipy.signal.sosfiltfilt(sos,
    values, axis=0)`` with its defaults (odd extension of :func:`padding_length` samples,
    initial states from :func:`sosfilt_zi` times the first value of each pass).

    Parameters
    ----------
    sos : ndarray, shape (n_sections, 6)
        Second-order sections (:func:`butter_lowpass_sos`).
    values : ndarray, shape (n_samples,) or (n_samples, n_columns)
        Signals [any unit], more than :func:`padding_length` samples.

    Returns
    -------
    ndarray, the shape of ``values``
        A new array (a view into the padded work array: one allocation in all).
    """
    values = np.asarray(values, dtype=float)
    pad = padding_length(sos)
    n = values.shape[0]
    if n <= pad:
        raise ValueError(f"a zero-phase filter needs more than {pad} samples, got {n}")
    block = values.reshape(n, -1)
    extended = np.empty((n + 2 * pad, block.shape[1]))
    extended[pad : pad + n] = block
    extended[:pad] = 2.0 * block[0] - block[pad:0:-1]
    extended[pad + n :] = 2.0 * block[-1] - block[-2 : -(pad + 2) : -1]
    sos = np.ascontiguousarray(sos, dtype=float)
    zi = sosfilt_zi(sos)
    _sosfilt_columns(sos, extended, zi[None] * extended[0][:, None, None], False)
    _sosfilt_columns(sos, extended, zi[None] * extended[-1][:, None, None], True)
    return extended[pad : pad + n].reshape(values.shape)
