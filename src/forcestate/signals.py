"""Small signal-processing helpers shared by the pipeline steps."""

from __future__ import annotations

import numpy as np

from forcestate.errors import InputError


def fourth_order_hold(values: np.ndarray) -> np.ndarray:
    """Euler-Maclaurin pre-correction of a first-order-hold input, shape (n_samples,).

    A first-order hold (linear interpolation between samples) integrates a sampled
    sinusoid with a relative gain error of (omega h)^2 / 12.  Feeding a linear filter
    u_k - (u_{k+1} - 2 u_k + u_{k-1}) / 12 instead of u_k cancels that term and leaves
    an error of order (omega h)^4.  At the first and last samples the second
    difference of the nearest three samples is used.
    """
    values = np.asarray(values, dtype=float)
    corrected = values.copy()
    if values.size < 3:
        return corrected
    second = values[2:] - 2.0 * values[1:-1] + values[:-2]
    corrected[1:-1] -= second / 12.0
    corrected[0] -= second[0] / 12.0
    corrected[-1] -= second[-1] / 12.0
    return corrected


def median(values: np.ndarray, *, overwrite: bool = False) -> float:
    """``float(numpy.median(values))`` of a 1-D array, bit for bit, by one partition.

    ``numpy.median``'s NaN check (``numpy.lib._utils_impl._median_nancheck``) imports
    ``numpy.ma`` on first use, 15-20 ms of every fresh command, and it asks ``partition``
    for both middle elements; here one selection places the upper middle element (and the
    largest, NaN sorting last as in numpy), and the lower one of an even size is the
    largest before it: about a fifth less time at 1e6 values.  NaN when any value is NaN.

    Parameters
    ----------
    values : ndarray, shape (n,)
        Values [any unit], n >= 1.
    overwrite : bool
        Partition ``values`` itself (a float64 array) instead of a copy.
    """
    values = np.asarray(values, dtype=float).ravel()
    n = values.size
    if n == 0:
        raise InputError("the median of no values is undefined")
    part = values if overwrite else values.copy()
    half = n // 2
    part.partition([half, n - 1])
    if np.isnan(part[-1]):
        return float("nan")
    if n % 2:
        return float(part[half])
    return float((np.max(part[:half]) + part[half]) / 2.0)


def __getattr__(name: str):
    """``cubic_lagrange`` (numba) from :mod:`forcestate.signals_kernels`, imported when
    asked for: the helpers here are numpy, and importing them does not load numba."""
    if name == "cubic_lagrange":
        from forcestate.signals_kernels import cubic_lagrange

        return cubic_lagrange
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def power_frequency(force, sample_rate: float, fraction: float) -> float:
    """Frequency [Hz] below which ``fraction`` of the force's (mean-removed) power lies.

    Never below the first non-zero bin of the spectrum (fs / n, or fs / 2^16 for records
    over 2^21 samples, whose spectrum is summed over 32 blocks).

    Raises
    ------
    InputError
        When the force is constant (it carries no excitation).
    """
    return power_frequencies(force, sample_rate, (fraction,))[0]


POWER_SAMPLES = 1 << 21  # longer records: the power spectrum from POWER_BLOCKS blocks
POWER_BLOCKS = 32
POWER_BLOCK = 1 << 16


def _power_spectrum(force: np.ndarray, sample_rate: float) -> tuple:
    """(frequencies, power) of the mean-removed force: its periodogram, or for a record
    over 2^21 samples the sum of the Hann-windowed periodograms of 32 evenly spread
    2^16-sample blocks (a bounded cost; the resolution is then fs / 2^16)."""
    mean = np.mean(force)
    if force.size <= POWER_SAMPLES:
        spectrum = np.abs(np.fft.rfft(force - mean)) ** 2
        return np.fft.rfftfreq(force.size, 1.0 / sample_rate), spectrum
    starts = np.linspace(0, force.size - POWER_BLOCK, POWER_BLOCKS).astype(np.int64)
    window = np.hanning(POWER_BLOCK)  # a line leaks into +-2 bins, not into the whole band
    spectrum = np.zeros(POWER_BLOCK // 2 + 1)
    for start in starts:
        block = (force[start : start + POWER_BLOCK] - mean) * window
        spectrum += np.abs(np.fft.rfft(block)) ** 2
    return np.fft.rfftfreq(POWER_BLOCK, 1.0 / sample_rate), spectrum


def power_frequencies(force, sample_rate: float, fractions) -> tuple:
    """:func:`power_frequency` for each of ``fractions``, from one spectrum of the force
    (:func:`_power_spectrum`: the whole record's up to 2^21 samples, else 32 blocks)."""
    force = np.asarray(force, dtype=float)
    freqs, spectrum = _power_spectrum(force, sample_rate)
    if spectrum.sum() == 0:
        raise InputError("the force channel is constant; it carries no excitation")
    cumulative = np.cumsum(spectrum) / spectrum.sum()
    out = []
    for fraction in fractions:
        index = min(int(np.searchsorted(cumulative, fraction)), freqs.size - 1)
        out.append(float(max(freqs[index], freqs[1])))
    return tuple(out)


MAX_WELCH_SEGMENTS = 256  # spectra of longer records average this many segments spread over them


def welch_density(
    values: np.ndarray, sample_rate: float, segment: int, max_segments: int = MAX_WELCH_SEGMENTS
) -> tuple[np.ndarray, np.ndarray]:
    """One-sided Welch power spectral density, at a bounded cost whatever the record length.

    ``scipy.signal.welch(values, sample_rate, nperseg=segment, detrend="linear")`` (periodic
    Hann window, half-overlapping segments, each linearly detrended, mean of the
    periodograms) when the record has at most ``max_segments`` segments; a longer record
    averages ``max_segments`` of its segments, evenly spread over it.  In numpy, so the
    smoother's design does not import scipy.signal.

    Parameters
    ----------
    values : ndarray, shape (n_samples,)
        One channel (SI), at least ``segment`` samples.
    sample_rate : float
        Sample rate fs [Hz].
    segment : int
        Samples per segment (even).
    max_segments : int
        Most segments averaged.

    Returns
    -------
    freqs : ndarray, shape (segment // 2 + 1,)
        Frequencies [Hz].
    density : ndarray, shape (segment // 2 + 1,)
        Power spectral density [unit^2 / Hz].
    """
    values = np.asarray(values, dtype=float)
    step = segment - segment // 2  # scipy's default overlap, segment // 2
    starts = np.arange(0, values.size - segment + 1, step)
    if starts.size > max_segments:
        starts = starts[np.linspace(0, starts.size - 1, max_segments).round().astype(int)]
    pieces = values[starts[:, None] + np.arange(segment)]
    ramp = np.arange(segment) - 0.5 * (segment - 1)
    pieces -= pieces.mean(axis=1, keepdims=True)
    pieces -= np.outer(pieces @ ramp / (ramp @ ramp), ramp)
    window = 0.5 - 0.5 * np.cos(2.0 * np.pi * np.arange(segment) / segment)
    power = np.abs(np.fft.rfft(pieces * window, axis=1)) ** 2
    density = power.mean(axis=0) / (sample_rate * np.sum(window**2))
    density[1 : (segment + 1) // 2] *= 2.0  # one-sided: all but DC (and Nyquist, even length)
    return np.fft.rfftfreq(segment, 1.0 / sample_rate), density
