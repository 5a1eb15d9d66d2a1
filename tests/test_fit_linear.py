"""Scaled least squares and sample selection."""

import numpy as np
import pytest

from forcestate.errors import InputError
from forcestate.fit.linear import fit_linear, sample_mask


def test_badly_scaled_columns_are_solved_to_machine_precision():
    rng = np.random.default_rng(3)
    x = 1e-3 * rng.normal(size=2000)
    v = 5e-2 * rng.normal(size=2000)
    design = np.column_stack([x, v, x**3, x**5])
    truth = np.array([1e5, 20.0, 3e10, 1e16])
    fit = fit_linear(design, design @ truth, ["k1", "b1", "k3", "k5"])
    np.testing.assert_allclose(
        fit.coefficients,
        truth,
        rtol=1e-9,
        atol=0,
        err_msg="coefficients of columns spanning 20 decades",
    )
    assert fit.statistics.condition_number < 1e3


def test_goodness_of_fit_figures():
    design = np.column_stack([np.ones(4), np.arange(4.0)])
    target = np.array([0.0, 1.0, 2.0, 4.0])
    fit = fit_linear(design, target, ["preload", "k1"])
    residual = target - design @ np.linalg.lstsq(design, target, rcond=None)[0]
    np.testing.assert_allclose(
        fit.statistics.rms_residual,
        np.sqrt(np.mean(residual**2)),
        rtol=1e-12,
        atol=0,
        err_msg="RMS residual [N]",
    )
    r2 = 1 - np.sum(residual**2) / np.sum((target - target.mean()) ** 2)
    np.testing.assert_allclose(fit.statistics.r2, r2, rtol=1e-12, atol=0, err_msg="R^2")


def test_sign_terms_skip_near_zero_velocity_and_the_transient():
    v = np.linspace(-1.0, 1.0, 201)
    mask = sample_mask(v, ["k1", "f_f"], settle_samples=10, sign_velocity_fraction=0.05)
    assert not mask[:10].any()
    assert not mask[np.abs(v) < 0.05].any()
    assert mask[(np.abs(v) >= 0.05) & (np.arange(201) >= 10)].all()
    assert sample_mask(v, ["k1", "b1"]).all(), "no sign term: every sample is used"
    wide = sample_mask(v, ["f_f"], sign_velocity_fraction=0.01, velocity_std=0.1)
    assert not wide[np.abs(v) < 0.3].any(), "3 sigma of the velocity estimate is excluded"


def test_unidentifiable_term_is_reported():
    design = np.column_stack([np.arange(10.0), np.zeros(10)])
    with pytest.raises(InputError, match="f_f"):
        fit_linear(design, np.arange(10.0), ["k1", "f_f"])
