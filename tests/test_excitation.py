"""Excitation signals."""

import numpy as np
import pytest

from forcestate.errors import InputError
from forcestate.excitation import modulated_sine, sine_sweep


def test_modulated_sine_rises_from_zero_to_peak_and_back():
    ex = modulated_sine(frequency=5.0, amplitude=50.0, cycles=40, sample_rate=500.0)
    assert ex.force.size == 40 * 100 + 1
    np.testing.assert_allclose(
        ex.force[[0, -1]], 0.0, rtol=0, atol=1e-9, err_msg="force starts and ends at zero [N]"
    )
    np.testing.assert_allclose(
        np.max(np.abs(ex.force)), 50.0, rtol=1e-3, atol=0, err_msg="peak force [N]"
    )
    half = ex.force.size // 2
    first, second = np.abs(ex.force[: half // 2]).max(), np.abs(ex.force[half - 100 : half]).max()
    assert first < second, "envelope rises in the first half"
    spectrum = np.abs(np.fft.rfft(ex.force))
    peak = np.fft.rfftfreq(ex.force.size, 1 / 500.0)[np.argmax(spectrum)]
    np.testing.assert_allclose(peak, 5.0, rtol=0.01, atol=0, err_msg="carrier frequency [Hz]")


def test_sweep_spans_its_band():
    ex = sine_sweep(2.0, 20.0, 10.0, duration=10.0, sample_rate=400.0)
    freqs = np.fft.rfftfreq(ex.force.size, 1 / 400.0)
    power = np.abs(np.fft.rfft(ex.force)) ** 2
    inside = power[(freqs >= 2.0) & (freqs <= 20.0)].sum() / power.sum()
    assert inside > 0.97, f"only {inside:.3f} of the sweep's power lies in 2-20 Hz"


def test_bad_excitation_arguments():
    with pytest.raises(InputError, match="twice the frequency"):
        modulated_sine(10.0, 1.0, 10, 15.0)
    with pytest.raises(InputError, match="positive"):
        modulated_sine(-1.0, 1.0, 10, 100.0)
