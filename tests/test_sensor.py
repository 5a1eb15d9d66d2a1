"""The sensor model: noise, bias, quantisation and delay per channel."""

import numpy as np
import pytest

from forcestate.errors import InputError
from forcestate.excitation import modulated_sine
from forcestate.simulate import measure, simulate


@pytest.fixture(scope="module")
def truth():
    ex = modulated_sine(10.0, 100.0, 20, 1000.0)
    return simulate({"k1": 1e5, "b1": 20.0}, 0.9, ex.force, ex.sample_rate)


def rms(values):
    return float(np.sqrt(np.mean(values**2)))


def test_noise_and_bias_are_fractions_of_each_channels_rms(truth):
    rec = measure(
        truth,
        noise={"displacement": 0.01},
        bias={"acceleration": 0.02},
        rng=np.random.default_rng(0),
    )
    noise = rec.displacement - truth.displacement
    np.testing.assert_allclose(
        np.std(noise),
        0.01 * rms(truth.displacement),
        rtol=0.05,
        atol=0,
        err_msg="displacement noise std [m]",
    )
    np.testing.assert_allclose(
        rec.acceleration - truth.acceleration,
        0.02 * rms(truth.acceleration),
        rtol=1e-9,
        atol=0,
        err_msg="constant accelerometer bias [m/s^2]",
    )
    np.testing.assert_array_equal(rec.force, truth.force)


def test_quantisation_to_one_part_in_40000_of_full_scale(truth):
    rec = measure(truth, resolution=1 / 40000)
    step = np.max(np.abs(truth.force)) / 40000
    levels = rec.force / step
    np.testing.assert_allclose(
        levels,
        np.round(levels),
        rtol=0,
        atol=1e-6,
        err_msg="force values sit on the quantisation grid",
    )
    assert np.max(np.abs(rec.force - truth.force)) <= 0.5 * step * (1 + 1e-9)


def test_time_delay_shifts_a_channel(truth):
    delay = 2.0 / truth.sample_rate
    rec = measure(truth, delay={"displacement": delay})
    np.testing.assert_allclose(
        rec.displacement[100:-10],
        truth.displacement[98:-12],
        rtol=0,
        atol=1e-12,
        err_msg="two-sample delay of the displacement [m]",
    )


def test_sensor_options_must_name_measured_channels(truth):
    with pytest.raises(InputError, match="velocity"):
        measure(truth, noise={"velocity": 0.01}, rng=np.random.default_rng(0))
    with pytest.raises(InputError, match="rng"):
        measure(truth, noise={"force": 0.01})
