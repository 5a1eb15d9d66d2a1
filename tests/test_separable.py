"""Variable projection: the deadband found without guessing it (Fig. 2 joint)."""

from __future__ import annotations

import numpy as np
import pytest

from forcestate.errors import InputError
from forcestate.excitation import modulated_sine
from forcestate.fit.separable import default_shape_range, projected_rss
from forcestate.pipeline import identify
from forcestate.simulate import measure, simulate

DEADBAND = {"k_db": 1.0e5, "x_db": 5.0e-4, "f_f": 5.0, "b1": 5.0}
MASS = 1.0


@pytest.fixture(scope="module")
def deadband_simulation():
    excitation = modulated_sine(8.0, 150.0, 60, 800.0)
    return simulate(DEADBAND, MASS, excitation.force, excitation.sample_rate)


def _check(result, tolerance):
    values = result.model.values()
    for name in ("x_db", "k_db", "f_f"):
        np.testing.assert_allclose(
            values[name], DEADBAND[name], rtol=tolerance, atol=0.0, err_msg=name
        )


def test_clean_deadband_within_one_percent(deadband_simulation):
    result = identify(measure(deadband_simulation), mass=MASS, terms="k_db,f_f,b1")
    _check(result, 0.01)
    assert result.shape_fit is not None
    assert not result.parameters["x_db"].fixed
    assert result.parameters["x_db"].stderr > 0


def test_noisy_biased_deadband_within_five_percent(deadband_simulation):
    recording = measure(
        deadband_simulation,
        noise={"force": 0.005, "acceleration": 0.005, "displacement": 0.005},
        bias={"acceleration": 0.005},
        rng=np.random.default_rng(7),
    )
    _check(identify(recording, mass=MASS, terms="k_db,f_f,b1"), 0.05)


def test_fixed_shape_is_not_searched(deadband_simulation):
    result = identify(
        measure(deadband_simulation), mass=MASS, terms="k_db,f_f,b1", shape={"x_db": 5e-4}
    )
    assert result.shape_fit is None
    assert result.parameters["x_db"].fixed


def test_projected_rss_matches_lstsq():
    rng = np.random.default_rng(0)
    design = rng.standard_normal((200, 3)) * np.array([1e-9, 1.0, 1e3])
    target = rng.standard_normal(200)
    residual = target - design @ np.linalg.lstsq(design, target, rcond=None)[0]
    np.testing.assert_allclose(
        projected_rss(design, target), residual @ residual, rtol=1e-10, atol=0.0
    )


def test_shape_ranges_from_data():
    x = np.sin(np.linspace(0, 20, 1000))
    v = np.cos(np.linspace(0, 20, 1000))
    band = default_shape_range("x_db", x, v, 100.0)
    assert band.lower == 0.0 and band.upper < 1.0 and np.all(np.diff(band.grid) > 0)
    assert default_shape_range("p", x, v, 100.0).log_scale
    with pytest.raises(InputError):
        default_shape_range("nonsense", x, v, 100.0)
