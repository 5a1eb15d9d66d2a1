"""The gain-restoring FIR of fit.consistency against numpy's convolution, in place or not."""

import numpy as np

from forcestate.fit.consistency import BandGain, _restore


def test_restoring_fir_equals_the_convolution_of_the_odd_reflected_record_in_place_too():
    gain = BandGain(3e-6, 100.0, 5, ())
    u = gain.curvature * 1000.0**2
    taps = np.array([0.0, 0.0, 1.0, 0.0, 0.0])
    taps += u * np.array([0.0, -1.0, 2.0, -1.0, 0.0])
    taps += u * u * np.array([1.0, -4.0, 6.0, -4.0, 1.0])
    rng = np.random.default_rng(0)
    for n in (1, 2, 3, 4, 5, 65_535, 65_536, 65_537, 65_538, 200_001):
        values = rng.standard_normal(n)
        padded = np.pad(values, 2, mode="reflect", reflect_type="odd")
        expected = np.convolve(padded, taps, mode="valid")
        np.testing.assert_allclose(
            _restore(values, gain, 1000.0), expected, rtol=0, atol=1e-14, err_msg=f"n={n}"
        )
        inplace = values.copy()
        assert _restore(inplace, gain, 1000.0, out=inplace) is inplace
        np.testing.assert_allclose(inplace, expected, rtol=0, atol=1e-14, err_msg=f"in place {n}")
