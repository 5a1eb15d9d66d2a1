"""The rows of a fit with a fitted mass (:mod:`forcestate.fit.problem`): the band filter is
exact where the fitted equation holds, so the friction samples left out of the fit (where the
model's F_F sign(x') is not the sticking force) do not leak into the fitted rows."""

from __future__ import annotations

import numpy as np
import pytest

from forcestate.estimation import States
from forcestate.excitation import modulated_sine
from forcestate.fit.problem import band_filter, band_sos, masked_band
from forcestate.pipeline import identify
from forcestate.simulate import simulate
from forcestate.zero_phase import sosfiltfilt

MASS = 0.9
COULOMB = {"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10, "f_f": 5.0}
TERMS = tuple(COULOMB)


def _coulomb_record(frequency: float):
    """Noise-free cubic + Coulomb joint under a modulated sine (60 cycles, 100 samples a
    cycle): its recording and its true states (x, x', x'' of the simulation)."""
    excitation = modulated_sine(frequency, 100.0, 60, 100.0 * frequency)
    sim = simulate(COULOMB, MASS, excitation.force, excitation.sample_rate)
    recording = sim.to_recording()
    true = States(
        np.asarray(sim.displacement, float),
        np.asarray(sim.velocity, float),
        np.asarray(sim.acceleration, float),
        sim.sample_rate,
        "true",
    )
    return recording, true


def test_masked_band_is_exact_on_the_rows_where_the_equation_holds():
    """target = columns @ c on the used rows and anything elsewhere: the filtered target
    equals the filtered columns @ c on every row (the unfiltered-gap filter did not)."""
    rng = np.random.default_rng(2)
    n, fs = 4000, 1000.0
    t = np.arange(n) / fs
    columns = np.column_stack([np.sin(2 * np.pi * 7 * t), np.cos(2 * np.pi * 3 * t), t])
    coefficients = np.array([2.0, -1.0, 0.5])
    used = np.abs(np.sin(2 * np.pi * 5 * t)) > 0.2  # 20 gaps, as at velocity reversals
    target = columns @ coefficients
    target[~used] += 10.0 * rng.standard_normal(np.count_nonzero(~used))  # sticking force
    sos = band_sos(type("Record", (), {"force": columns[:, 0], "sample_rate": fs})())
    assert sos is not None, "a 7 Hz force at 1 kHz has a band filter"
    expected = masked_band(sos, columns, used) @ coefficients
    got = masked_band(sos, target, used)
    scale = np.max(np.abs(expected))
    np.testing.assert_allclose(
        got, expected, rtol=0, atol=1e-12 * scale, err_msg="masked filter of the target [N]"
    )
    leaked = sosfiltfilt(sos, target) - sosfiltfilt(sos, columns) @ coefficients
    assert np.max(np.abs(leaked[used])) > 1e-2 * scale, "the unmasked filter leaks the gaps"


def test_band_filter_keeps_the_rows_before_the_start_up_and_zeroes_the_unused():
    """Rows before ``settle`` are returned as they are; the rest is the masked filter."""
    n, fs = 3000, 1000.0
    t = np.arange(n) / fs
    record = type("Record", (), {"force": np.sin(2 * np.pi * 5 * t), "sample_rate": fs})()
    states = type("S", (), {"settle_samples": 40})()
    used = np.ones(n, dtype=bool)
    used[:40] = False
    used[1000:1010] = False
    values = np.column_stack([np.sin(2 * np.pi * 5 * t), t**2])
    got = band_filter(record, states, used)(values)
    np.testing.assert_array_equal(got[:40], values[:40], err_msg="start-up rows untouched")
    expected = masked_band(band_sos(record), values[40:], used[40:])
    np.testing.assert_allclose(
        got[40:], expected, rtol=0, atol=1e-14, err_msg="masked filter after the start-up"
    )


@pytest.mark.parametrize("frequency", [3.0, 5.0])
def test_fitted_mass_of_a_noise_free_coulomb_joint_with_true_states_is_exact(frequency):
    """With the exact states the fitted mass and every coefficient are exact (the filter
    over every sample gave -1.03 kg at 3 Hz and 0.73 kg at 5 Hz, b1 18.0 and 24.2 N s/m)."""
    recording, true = _coulomb_record(frequency)
    result = identify(recording, fit_mass=True, terms=TERMS, states=true)
    np.testing.assert_allclose(
        result.model.mass.value, MASS, rtol=1e-9, atol=0, err_msg=f"mass [kg] at {frequency} Hz"
    )
    for name, value in COULOMB.items():
        np.testing.assert_allclose(
            result.parameters[name].value,
            value,
            rtol=1e-9,
            atol=0,
            err_msg=f"{name} [SI] at {frequency} Hz",
        )


def test_fitted_mass_of_a_noise_free_coulomb_joint_at_3_hz_with_the_smoother():
    """The default estimator at 3 Hz (inertial force 1.4 % of F): M within 0.5 % and b1
    within 0.1 % (the filter over every sample gave 4.9 kg and b1 22.0 N s/m)."""
    recording, _ = _coulomb_record(3.0)
    result = identify(recording, fit_mass=True, terms=TERMS)
    np.testing.assert_allclose(
        result.model.mass.value, MASS, rtol=5e-3, atol=0, err_msg="mass [kg] at 3 Hz"
    )
    np.testing.assert_allclose(
        result.parameters["b1"].value, 20.0, rtol=1e-3, atol=0, err_msg="b1 [N s/m] at 3 Hz"
    )
    ratio = result.analysis.inertial_force_ratio
    assert 0.005 < ratio < 0.05, ratio
    notes = [w for w in result.warnings if w.startswith("the fitted mass rests on")]
    assert len(notes) == 1 and f"{1.0 / ratio:.3g} e" in notes[0], result.warnings


def test_jacobian_differences_a_negative_real_shape_about_itself():
    """A shape of the ``"real"`` domain (Bouc-Wen's beta_delta) below zero is differenced
    about its value: the old lower point was clamped at 0, which made the column the
    secant between 0 and the value (here the slope of a quadratic at -1100 came out as
    the mean slope over [-1100, 0])."""
    from forcestate.fit.problem import jacobian

    grid = np.linspace(-1.0, 1.0, 7)

    def rows(shape):  # one column, the model value b^2 * grid: d/db = 2 b grid
        return (shape["beta_delta"] ** 2 * grid)[:, None]

    shape = {"beta_delta": -1100.0}
    columns = jacobian(rows, shape, ["beta_delta"], np.array([1.0]), rows(shape))
    np.testing.assert_allclose(
        columns[:, 1],
        2.0 * shape["beta_delta"] * grid,
        rtol=1e-9,
        atol=1e-9,
        err_msg="d(model)/d(beta_delta) at a negative beta_delta",
    )
    # a non-negative shape near 0 keeps its lower point at 0 (x_db: a width)
    near_zero = {"x_db": 1e-5}

    def width_rows(shape):
        return (np.sqrt(shape["x_db"]) * grid)[:, None]

    width = jacobian(width_rows, near_zero, ["x_db"], np.array([1.0]), width_rows(near_zero))
    assert np.all(np.isfinite(width)), "x_db differenced inside its domain"
