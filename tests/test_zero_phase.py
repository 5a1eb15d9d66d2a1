"""The zero-phase Butterworth of a fitted mass's band filter against scipy.signal."""

import numpy as np
import pytest
from scipy import signal

from forcestate.zero_phase import butter_lowpass_sos, padding_length, sosfilt_zi, sosfiltfilt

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
    rng = np.random.default_rng(3)
    columns = rng.standard_normal((5000, 3)).cumsum(axis=0) + 40.0  # offset: the edge states
    sos = signal.butter(order, cutoff, fs=fs, output="sos")
    expected = signal.sosfiltfilt(sos, columns, axis=0)
    scale = np.max(np.abs(expected))
    np.testing.assert_allclose(
        sosfiltfilt(sos, columns), expected, rtol=0, atol=1e-12 * scale, err_msg="columns [any]"
    )
    np.testing.assert_allclose(
        sosfiltfilt(sos, columns[:, 1]),
        expected[:, 1],
        rtol=0,
        atol=1e-12 * scale,
        err_msg="one channel [any]",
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
