"""The observer's noise covariance and the damping-bias warning it drives."""

import re

import numpy as np
import pytest

from forcestate.estimation import estimate_states, observer_gains, run_observer
from forcestate.estimation.observer_noise import (
    linear_coefficient_bias,
    observer_error_covariance,
    observer_noise_warnings,
)
from forcestate.estimation.smoother_noise import noise_level
from forcestate.pipeline import identify
from forcestate.recording import Recording

FS = 2000.0
F_TEST = 2.0
STIFFNESS, DAMPING, MASS = 1e5, 5.0, 1.0


@pytest.mark.parametrize(
    "outputs, augmented",
    [(("displacement",), True), (("displacement",), False), (("displacement", "velocity"), True)],
)
def test_error_covariance_matches_the_filtered_noise(outputs, augmented):
    """The closed form equals the covariance of run_observer applied to white noise."""
    gains = observer_gains(10.0, 1000.0, outputs=outputs, augmented=augmented)
    std = {"displacement": 1e-6, "acceleration": 1e-2, "velocity": 1e-4}
    rng = np.random.default_rng(3)
    noise = {name: level * rng.standard_normal(200_000) for name, level in std.items()}
    velocity = noise["velocity"] if "velocity" in outputs else None
    out = run_observer(gains, noise["acceleration"], noise["displacement"], velocity)
    errors = np.vstack([out["displacement"], out["velocity"], out["acceleration"]])[:, 2000:]
    simulated = np.cov(errors)
    predicted = observer_error_covariance(gains, std)
    np.testing.assert_allclose(
        np.sqrt(np.diag(predicted)),
        np.sqrt(np.diag(simulated)),
        rtol=0.02,
        err_msg="standard deviations of the estimates' errors",
    )
    correlation = predicted[0, 1] / np.sqrt(predicted[0, 0] * predicted[1, 1])
    measured = simulated[0, 1] / np.sqrt(simulated[0, 0] * simulated[1, 1])
    np.testing.assert_allclose(correlation, measured, atol=0.02, err_msg="x-v error correlation")


def _spring_damper(noise_fraction, seed=0, seconds=30.0):
    """A 2 Hz sine on k = 1e5 N/m, b = 5 N s/m, M = 1 kg at 2 kHz (the explorer's N3 case),
    white noise of ``noise_fraction`` of its RMS on the displacement only."""
    t = np.arange(int(seconds * FS)) / FS
    w = 2 * np.pi * F_TEST
    x = 5e-4 * np.sin(w * t)
    v = 5e-4 * w * np.cos(w * t)
    a = -5e-4 * w**2 * np.sin(w * t)
    force = MASS * a + STIFFNESS * x + DAMPING * v
    rng = np.random.default_rng(seed)
    noisy = x + noise_fraction * np.sqrt(np.mean(x**2)) * rng.standard_normal(x.size)
    record = Recording.from_arrays(sample_rate=FS, force=force, displacement=noisy, acceleration=a)
    return record, (x, v, a)


def _bias_warnings(record):
    """The damping-bias warning of an observer run on ``record``, the noise levels from
    the smoother's estimator."""
    gains = estimate_states(record, "observer").design
    out = run_observer(gains, record.acceleration, record.displacement)
    noise = {
        name: noise_level(getattr(record, name), FS)[0] for name in ("acceleration", "displacement")
    }
    used = np.arange(record.n_samples) >= gains.settle_samples
    return observer_noise_warnings(
        gains, noise, out["displacement"], out["velocity"], record.force, used
    )


def test_displacement_noise_warns_of_the_damping_bias_it_causes():
    """0.4 % displacement noise: the damping is biased low by ~15 %; the warning says so."""
    record, _ = _spring_damper(0.004)
    found = _bias_warnings(record)
    assert len(found) == 1, f"expected the damping-bias warning, got {found}"
    stated = float(re.search(r"biased low by about ([0-9.]+) %", found[0]).group(1))
    result = identify(record, mass=MASS, terms=["k1", "b1"], estimator="observer")
    fitted = result.model.parameters["b1"].value / DAMPING - 1.0
    assert fitted < -0.08, f"the observer's damping should be biased low here, got {fitted}"
    assert 0.5 * abs(fitted) < stated / 100 < 1.5 * abs(fitted), (
        f"stated bias {stated} % against the fitted {100 * fitted:.1f} %"
    )


def test_first_order_bias_explains_the_fitted_damping():
    """With the true coefficients and the inertia term the closed form predicts the mean
    fitted bias (over seeds) to within its scatter."""
    fitted = []
    for seed in range(4):
        record, _ = _spring_damper(0.004, seed=seed, seconds=10.0)
        result = identify(record, mass=MASS, terms=["k1", "b1"], estimator="observer")
        fitted.append(result.model.parameters["b1"].value / DAMPING - 1.0)
    record, (x, v, _) = _spring_damper(0.004, seconds=10.0)
    gains = estimate_states(record, "observer").design
    noise = {"displacement": 0.004 * np.sqrt(np.mean(x**2))}
    errors = observer_error_covariance(gains, noise)
    states = np.cov(np.vstack([x, v])) + errors[:2, :2]
    delta = linear_coefficient_bias(
        states, errors[:2, :2], [STIFFNESS, DAMPING], -MASS * errors[:2, 2]
    )
    np.testing.assert_allclose(
        np.mean(fitted), delta[1] / DAMPING, atol=0.04, err_msg="mean fitted vs predicted bias"
    )


@pytest.mark.parametrize("noise_fraction", [0.0, 0.0005])
def test_no_warning_on_clean_or_low_noise_records(noise_fraction):
    record, _ = _spring_damper(noise_fraction)
    found = _bias_warnings(record)
    assert not found, f"unexpected warning: {found}"


def test_observer_states_and_identify_carry_the_warning():
    """The in-memory observer attaches the warning to its states and to identify's result;
    none on a clean record."""
    record, _ = _spring_damper(0.004)
    states = estimate_states(record, "observer")
    assert states.warnings == tuple(_bias_warnings(record)), states.warnings
    result = identify(record, mass=MASS, terms=["k1", "b1"], estimator="observer")
    assert any(w.startswith("observer velocity carries") for w in result.warnings)
    clean, _ = _spring_damper(0.0)
    assert not estimate_states(clean, "observer").warnings
