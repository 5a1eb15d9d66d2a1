"""The spectral estimator's default cut-off keeps the response's harmonics (issue B3).

A cubic joint driven by a 10 Hz modulated sine moves at 30, 50, 70 Hz too; the former
default (1.25 x the force's band, 13.1 Hz) removed them and left k3 at a third of its
value, with the warning "states low-passed at 13.12 Hz" only.
"""

from __future__ import annotations

import numpy as np
import pytest

from forcestate.estimation import estimate_states
from forcestate.estimation.spectral import (
    default_cutoff,
    default_estimator,
    force_band_cutoff,
)
from forcestate.excitation import modulated_sine
from forcestate.pipeline import identify
from forcestate.recording import Recording
from forcestate.simulate import simulate

FS = 1000.0  # [Hz]
MASS = 0.9  # [kg]
CUBIC = {"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10}


def _displacement_record(values, noise=0.0, seed=0):
    ex = modulated_sine(10.0, 100.0, 60, FS)
    sim = simulate(values, MASS, ex.force, ex.sample_rate)
    x = sim.displacement
    if noise:
        rng = np.random.default_rng(seed)
        x = x + noise * np.std(x) * rng.standard_normal(x.size)
    return Recording.from_arrays(sample_rate=FS, force=ex.force, displacement=x)


@pytest.fixture(scope="module")
def cubic_record():
    return _displacement_record(CUBIC)


def test_default_cutoff_keeps_the_harmonics_of_a_cubic_joint(cubic_record):
    band = force_band_cutoff(cubic_record.force, FS)
    cutoff = default_cutoff(cubic_record.force, cubic_record.displacement, FS)
    np.testing.assert_allclose(band, 13.12, rtol=1e-3, atol=0, err_msg="the force's band [Hz]")
    assert cutoff > 7 * 10.0, f"cut-off {cutoff} Hz must keep the 3rd, 5th and 7th harmonics"
    assert cutoff <= 0.45 * FS, cutoff
    states = estimate_states(cubic_record, "spectral")
    (warning,) = states.warnings
    assert warning.startswith(f"states low-passed at {cutoff:.4g} Hz"), warning
    assert "noise floor" in warning, warning


@pytest.mark.parametrize(
    ("objective", "estimator"), [("displacement", None), ("equation", "spectral")]
)
def test_noise_free_cubic_record_gives_k3(cubic_record, objective, estimator):
    """Noise-free: every coefficient to 1e-5 (the states' error is the simulator's, about
    3e-7; the former cut-off gave k3 0.23 and 0.36 of the truth)."""
    if estimator is None:
        assert default_estimator(cubic_record, objective) == "spectral"
    result = identify(
        cubic_record, mass=MASS, terms="k1,b1,k3", estimator=estimator, objective=objective
    )
    assert result.states.estimator == "spectral"
    for name, value in CUBIC.items():
        np.testing.assert_allclose(
            result.model.parameters[name].value,
            value,
            rtol=1e-5,
            atol=0,
            err_msg=f"{name}, {objective} objective",
        )


def test_noisy_cubic_record_gives_k3_within_its_interval():
    """0.5 % displacement noise: the cut-off stops where the harmonics meet the noise
    floor (70 Hz) and k3 lies within three standard errors (it was 11 below)."""
    record = _displacement_record(CUBIC, noise=0.005, seed=1)
    cutoff = default_cutoff(record.force, record.displacement, FS)
    assert 50.0 < cutoff < 120.0, cutoff
    result = identify(record, mass=MASS, terms="k1,b1,k3", estimator="spectral")
    for name, value in CUBIC.items():
        parameter = result.model.parameters[name]
        assert abs(parameter.value - value) < 3 * parameter.stderr, (name, parameter)


def test_linear_noisy_record_keeps_the_force_band():
    """A linear joint's displacement above the force's band is noise: the band is kept."""
    record = _displacement_record({"k1": 1.0e5, "b1": 20.0}, noise=0.005, seed=2)
    band = force_band_cutoff(record.force, FS)
    cutoff = default_cutoff(record.force, record.displacement, FS)
    assert cutoff == band, (cutoff, band)
    (warning,) = estimate_states(record, "spectral").warnings
    assert "(the force's band; above it the displacement's spectrum is at its noise floor)" in (
        warning
    ), warning


def test_a_given_cutoff_below_the_harmonics_says_what_it_removes(cubic_record):
    states = estimate_states(cubic_record, "spectral", cutoff=13.12)
    (warning,) = states.warnings
    assert warning.startswith("states low-passed at 13.12 Hz (as given): "), warning
    assert "removed with the response's harmonics" in warning, warning
    assert "nonlinear terms" in warning and "biased" in warning, warning
