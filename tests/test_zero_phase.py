"""The zero-phase Butterworth of a fitted mass's band filter against scipy.signal."""

import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from forcestate.zero_phase import butter_lowpass_sos, padding_length, sosfilt_zi, sosfiltfilt
from numba_references import sosfilt_columns

SMALLEST_CUTOFF = 10.0 / 2**21  # the least f_c / f_s the fit requests (see below)
ROUNDED_BELOW = 5e-3  # f_c / f_s under which scipy's own rounding nears 1e-12 of max|x|
CASES = [(4, 37.5, 1000.0), (4, 120.0, 1000.0), (4, 0.8, 1000.0), (2, 55.0, 2048.0), (6, 3.0, 20.0)]


@pytest.mark.parametrize(("order", "cutoff", "fs"), CASES)
def test_design_equals_scipy_butter(order, cutoff, fs):
    ours = butter_lowpass_sos(order, cutoff, fs)
    theirs = signal.butter(order, cutoff, fs=fs, output="sos")
    np.testing.assert_allclose(
        ours, theirs, rtol=1e-12, atol=0, err_msg="second-order sections [1]"
    )
    np.testing.assert_allclose(
        sosfilt_zi(ours),
        signal.sosfilt_zi(theirs),
        rtol=1e-12,
        atol=1e-15,
        err_msg="initial section states [1]",
    )
    assert padding_length(ours) == 3 * (2 * ours.shape[0] + 1)


@pytest.mark.parametrize(("order", "cutoff", "fs"), CASES)
def test_filter_equals_scipy_sosfiltfilt(order, cutoff, fs):
    """Within 1e-14 of max|x| of the double-double run of scipy's algorithm, and 1e-12 of
    scipy itself where scipy's own rounding is below that (f_c >= ROUNDED_BELOW f_s; at 0.8 Hz of
    1 kHz scipy is 1.3e-12 of max|x| off the double-double run, the modal form 2e-14)."""
    rng = np.random.default_rng(3)
    columns = rng.standard_normal((5000, 3)).cumsum(axis=0) + 40.0  # offset: the edge states
    sos = signal.butter(order, cutoff, fs=fs, output="sos")
    exact = _exact_sosfiltfilt(sos, columns)
    scale = np.max(np.abs(exact))
    references = [("double-double", exact, 1e-14)]
    if cutoff >= ROUNDED_BELOW * fs:
        references.append(("scipy", signal.sosfiltfilt(sos, columns, axis=0), 1e-12))
    for name, expected, share in references:
        np.testing.assert_allclose(
            sosfiltfilt(sos, columns),
            expected,
            rtol=0,
            atol=share * scale,
            err_msg=f"columns against {name} [any]",
        )
        np.testing.assert_allclose(
            sosfiltfilt(sos, columns[:, 1]),
            expected[:, 1],
            rtol=0,
            atol=share * scale,
            err_msg=f"one channel against {name} [any]",
        )


def test_filter_passes_band_and_stops_above():
    """Property: unit gain well inside the band, the squared Butterworth gain above it."""
    fs, cutoff = 1000.0, 50.0
    t = np.arange(20000) / fs
    sos = butter_lowpass_sos(4, cutoff, fs)
    inside = np.sin(2 * np.pi * 2.0 * t)
    above = np.sin(2 * np.pi * 125.0 * t)
    middle = slice(2000, -2000)
    np.testing.assert_allclose(
        sosfiltfilt(sos, inside)[middle], inside[middle], atol=1e-6, err_msg="2 Hz passed [1]"
    )
    gain = 1.0 / np.sqrt(1.0 + (np.tan(np.pi * 125.0 / fs) / np.tan(np.pi * cutoff / fs)) ** 8)
    np.testing.assert_allclose(
        np.max(np.abs(sosfiltfilt(sos, above)[middle])),
        gain**2,
        rtol=1e-4,
        err_msg="125 Hz (sampled at its peaks): the squared Butterworth gain [1]",
    )


def test_short_records_and_bad_designs_are_refused():
    sos = butter_lowpass_sos(4, 10.0, 1000.0)
    with pytest.raises(ValueError, match="more than 15 samples"):
        sosfiltfilt(sos, np.ones(15))
    with pytest.raises(ValueError, match="even"):
        butter_lowpass_sos(3, 10.0, 1000.0)
    with pytest.raises(ValueError, match="fs/2"):
        butter_lowpass_sos(4, 600.0, 1000.0)


# The modal form against scipy, the numba kernel it replaced, and extended precision.
# (_exact_sosfiltfilt, used above, is defined here.)
#
# Accuracy: a direct form II transposed section rounds its states every sample, and near
# z = 1 (poles ~ 2 pi f_c / f_s from it) the rounding is amplified ~ (f_s / f_c)^1.5; at the
# smallest cut-off the fit asks for, 10 f_s / 2^21 (power_frequency's resolution f_s / n,
# at most 2^21 samples, times 10), scipy's own result is off by ~2e-9 of max|x|.  So the
# filter is compared with a double-double run of the same direct form (the same stored
# coefficients, padding and sosfilt_zi; the states zi * x[0] not rounded: what scipy
# computes without its rounding) at 1e-14 of max|x| over the whole range (measured:
# ~1e-15), and with scipy.signal and the old kernel at 1e-12 of max|x| where their own
# rounding stays below ~1e-13 (f_c >= 5e-3 f_s).


@numba.njit(cache=True, inline="always")
def _two_sum(a, b):  # pragma: no cover - compiled
    total = a + b
    back = total - a
    return total, (a - (total - back)) + (b - back)


@numba.njit(cache=True, inline="always")
def _two_product(a, b):  # pragma: no cover - compiled
    """Dekker's exact product a b = high + low (without fma)."""
    product = a * b
    split = 134217729.0  # 2^27 + 1
    ca, cb = split * a, split * b
    a_high, b_high = ca - (ca - a), cb - (cb - b)
    a_low, b_low = a - a_high, b - b_high
    low = ((a_high * b_high - product) + a_high * b_low + a_low * b_high) + a_low * b_low
    return product, low


@numba.njit(cache=True, inline="always")
def _dd_axpy(coefficient, high, low, add_high, add_low):  # pragma: no cover - compiled
    """coefficient (double) * (high + low) + (add_high + add_low), double-double."""
    product, error = _two_product(coefficient, high)
    error += coefficient * low
    total, carry = _two_sum(product, add_high)
    carry += error + add_low
    result = total + carry
    return result, carry - (result - total)


@numba.njit(cache=True)
def _dd_sosfilt(sos, high, low, state_high, state_low, backward):  # pragma: no cover
    """scipy's sosfilt of one signal (high + low) in double-double, in place, from the
    section states (state_high + state_low) (n_sections, 2)."""
    n = high.size
    for step in range(n):
        i = n - 1 - step if backward else step
        c_high, c_low = high[i], low[i]
        for s in range(sos.shape[0]):
            z_high, z_low = state_high[s, 0], state_low[s, 0]
            new_high, new_low = _dd_axpy(sos[s, 0], c_high, c_low, z_high, z_low)
            h, lo = _dd_axpy(sos[s, 1], c_high, c_low, state_high[s, 1], state_low[s, 1])
            state_high[s, 0], state_low[s, 0] = _dd_axpy(-sos[s, 4], new_high, new_low, h, lo)
            h, lo = _dd_axpy(sos[s, 2], c_high, c_low, 0.0, 0.0)
            state_high[s, 1], state_low[s, 1] = _dd_axpy(-sos[s, 5], new_high, new_low, h, lo)
            c_high, c_low = new_high, new_low
        high[i], low[i] = c_high, c_low


def _extended(sos, column):
    pad = padding_length(sos)
    start = 2.0 * column[0] - column[pad:0:-1]
    end = 2.0 * column[-1] - column[-2 : -(pad + 2) : -1]
    return np.concatenate([start, column, end]), pad


def _dd_states(zi, high, low):
    """zi * (high + low) in double-double: (high parts, low parts), each zi's shape."""
    pairs = [_two_product(z, high) for z in zi.ravel()]
    state_high = np.array([pair[0] for pair in pairs]).reshape(zi.shape)
    state_low = np.array([pair[1] + z * low for pair, z in zip(pairs, zi.ravel(), strict=True)])
    return state_high, state_low.reshape(zi.shape)


def _exact_sosfiltfilt(sos, values):
    """scipy's sosfiltfilt (axis 0) in double-double: the same stored sections, padding and
    sosfilt_zi, the initial states zi * x[0] (and zi * y[-1]) not rounded to doubles."""
    zi = sosfilt_zi(sos)
    out = np.empty_like(values)
    for j in range(values.shape[1]):
        high, pad = _extended(sos, values[:, j])
        low = np.zeros_like(high)
        _dd_sosfilt(sos, high, low, *_dd_states(zi, high[0], 0.0), False)
        _dd_sosfilt(sos, high, low, *_dd_states(zi, high[-1], low[-1]), True)
        out[:, j] = (high + low)[pad : pad + values.shape[0]]
    return out


def _old_sosfiltfilt(sos, values):
    """The numba kernel this package used (tests/numba_references.py), as it was called."""
    zi = sosfilt_zi(sos)
    out = np.empty_like(values)
    for j in range(values.shape[1]):
        extended, pad = _extended(sos, values[:, j])
        block = extended[:, None].copy()
        sosfilt_columns(sos, block, zi[None] * block[0][:, None, None], False)
        sosfilt_columns(sos, block, zi[None] * block[-1][:, None, None], True)
        out[:, j] = block[pad : pad + values.shape[0], 0]
    return out


def _record(rng, size, columns):
    """Random walks with an offset (the edge states) plus white noise (the stop band)."""
    walk = rng.standard_normal((size, columns)).cumsum(axis=0)
    return walk + 40.0 + rng.standard_normal((size, columns))


@settings(max_examples=60, deadline=None)
@given(
    size=st.integers(min_value=28, max_value=6000),
    columns=st.integers(min_value=1, max_value=3),
    position=st.floats(min_value=0.0, max_value=1.0),
    seed=st.integers(min_value=0, max_value=2**32 - 1),
)
def test_filter_equals_scipy_and_extended_precision_over_the_fits_cutoffs(
    size, columns, position, seed
):
    """Order 4 (the fit's), f_c / f_s log-uniform from 10 / n (the least the fit requests of
    an n-sample record) to 0.4 (the most), any length past the padding, 1-3 columns."""
    low = max(10.0 / size, SMALLEST_CUTOFF)
    relative = low * (0.4 / low) ** position
    values = _record(np.random.default_rng(seed), size, columns)
    sos = butter_lowpass_sos(4, relative, 1.0)
    ours = sosfiltfilt(sos, values)
    scale = np.max(np.abs(values))
    np.testing.assert_allclose(
        ours,
        _exact_sosfiltfilt(sos, values),
        rtol=0,
        atol=1e-14 * scale,
        err_msg=f"double-double reference at f_c/f_s = {relative:.3g} [any]",
    )
    if relative >= ROUNDED_BELOW:
        expected = signal.sosfiltfilt(sos, values, axis=0)
        np.testing.assert_allclose(
            ours, expected, rtol=0, atol=1e-12 * scale, err_msg=f"scipy at {relative:.3g} [any]"
        )
        np.testing.assert_allclose(
            ours,
            _old_sosfiltfilt(sos, values),
            rtol=0,
            atol=1e-12 * scale,
            err_msg=f"the numba kernel at {relative:.3g} [any]",
        )


@pytest.mark.parametrize("exponent", [12, 16, 21])
def test_filter_at_the_smallest_cutoff_of_a_record(exponent):
    """n = 2^k samples at f_c = 10 f_s / n, the poles nearest z = 1 that record can get
    (2^21: the least of all): within 1e-14 of the double-double run, where scipy's
    direct form (and the numba kernel, the same operations) is off by far more."""
    size = 2**exponent
    values = _record(np.random.default_rng(exponent), size, 1)
    sos = butter_lowpass_sos(4, 10.0 / size, 1.0)
    exact = _exact_sosfiltfilt(sos, values)
    scale = np.max(np.abs(values))
    np.testing.assert_allclose(
        sosfiltfilt(sos, values), exact, rtol=0, atol=1e-14 * scale, err_msg="modal form [any]"
    )
    direct = signal.sosfiltfilt(sos, values, axis=0)
    np.testing.assert_allclose(
        _old_sosfiltfilt(sos, values), direct, rtol=0, atol=1e-15 * scale, err_msg="kernel [any]"
    )
    if exponent == 21:  # the direct form's own rounding, as the comment above states
        assert np.max(np.abs(direct - exact)) > 1e-10 * scale


def test_sections_without_complex_poles_are_refused():
    sos = np.array([[1.0, 0.0, 0.0, 1.0, -0.5, 0.0]])  # one real pole at 0.5
    with pytest.raises(ValueError, match="complex-conjugate poles"):
        sosfiltfilt(sos, np.ones(100))


def test_double_double_reference_is_exact_to_about_1e_31():
    """The reference's arithmetic itself: c (h + l) + (H + L) against exact rationals."""
    from fractions import Fraction

    rng = np.random.default_rng(11)
    for _ in range(200):
        c, h, big = rng.standard_normal(3) * 10.0 ** rng.integers(-3, 4, size=3)
        low, add_low = h * 1e-17 * rng.standard_normal(), big * 1e-17 * rng.standard_normal()
        high_out, low_out = _dd_axpy(c, h, low, big, add_low)
        exact = Fraction(c) * (Fraction(h) + Fraction(low)) + Fraction(big) + Fraction(add_low)
        error = abs(Fraction(high_out) + Fraction(low_out) - exact)
        size = abs(Fraction(c) * Fraction(h)) + abs(Fraction(big))
        assert error <= Fraction(1, 10**31) * size, float(error / size)
