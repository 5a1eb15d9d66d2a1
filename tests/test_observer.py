"""The paper's estimation filter (Eqs. 7-11, A1-A9)."""

import numpy as np
import pytest

from forcestate.errors import InputError
from forcestate.estimation import estimate_states, observer_gains, run_observer
from forcestate.recording import Recording

FS = 1000.0
F_TEST = 10.0


def kinematics(n=6000, fs=FS, f=F_TEST):
    t = np.arange(n) / fs
    w = 2 * np.pi * f
    x = 1e-3 * np.sin(w * t) + 4e-4 * np.sin(2 * w * t + 0.3)
    v = 1e-3 * w * np.cos(w * t) + 4e-4 * 2 * w * np.cos(2 * w * t + 0.3)
    a = -1e-3 * w**2 * np.sin(w * t) - 4e-4 * (2 * w) ** 2 * np.sin(2 * w * t + 0.3)
    return x, v, a


def test_default_gains_follow_the_papers_rule():
    design = observer_gains(F_TEST, FS)
    sigma = np.log(20.0) / (20.0 / FS)
    omega = 3 * 2 * np.pi * F_TEST
    expected = np.sort_complex(np.array([-sigma + 1j * omega, -sigma - 1j * omega, -sigma]))

    def by_imag(poles):
        return np.asarray(sorted(poles, key=lambda p: p.imag))

    np.testing.assert_allclose(
        by_imag(design.poles),
        by_imag(expected),
        rtol=1e-9,
        atol=0,
        err_msg="error-dynamics poles [1/s]",
    )
    # the paper's rule, read off the designed poles: the slowest error mode decays to 5 %
    # in 20 time steps (exp(Re(p) 20 h) = 0.05)
    slowest = np.max(np.real(design.poles))
    np.testing.assert_allclose(
        np.exp(slowest * 20 / FS), 0.05, rtol=1e-9, atol=0, err_msg="decay over 20 samples"
    )
    k1, k2, k3 = design.gains[:, 0]
    # characteristic polynomial s^3 + k1 s^2 + k2 s + k3
    np.testing.assert_allclose(
        np.poly(expected).real[1:],
        [k1, k2, k3],
        rtol=1e-9,
        atol=0,
        err_msg="gains are the polynomial's coefficients",
    )


def test_consistent_measurements_give_the_true_states():
    x, v, a = kinematics()
    design = observer_gains(3 * F_TEST, FS)
    out = run_observer(design, a, x)
    # the fourth-order input correction looks one sample ahead: the last sample is excluded
    sl = slice(design.settle_samples, -1)
    np.testing.assert_allclose(
        out["velocity"][sl],
        v[sl],
        rtol=0,
        atol=2e-5 * np.abs(v).max(),
        err_msg="velocity from exact a and x [m/s]",
    )
    np.testing.assert_allclose(
        out["displacement"][sl],
        x[sl],
        rtol=0,
        atol=1e-5 * np.abs(x).max(),
        err_msg="displacement [m]",
    )


def test_augmented_state_removes_a_constant_accelerometer_bias():
    x, v, a = kinematics()
    bias = 0.05 * np.sqrt(np.mean(a**2))
    design = observer_gains(3 * F_TEST, FS, augmented=True)
    out = run_observer(design, a + bias, x)
    sl = slice(design.settle_samples, -1)
    # to within the fourth-order discretisation error, (omega h)^4 ~ 3e-4 of the acceleration
    np.testing.assert_allclose(
        out["bias"][sl],
        -bias,
        rtol=0,
        atol=3e-4 * np.abs(a).max(),
        err_msg="estimated bias state [m/s^2]",
    )
    np.testing.assert_allclose(
        out["velocity"][sl],
        v[sl],
        rtol=0,
        atol=2e-5 * np.abs(v).max(),
        err_msg="no steady-state velocity error (Eq. A9) [m/s]",
    )
    np.testing.assert_allclose(
        out["acceleration"][sl],
        a[sl],
        rtol=0,
        atol=1e-3 * np.abs(a).max(),
        err_msg="corrected acceleration",
    )


def test_without_the_bias_state_the_error_is_eq_a6():
    n = 4000
    bias = 0.2
    design = observer_gains(F_TEST, FS, augmented=False)
    k1, k2 = design.gains[:, 0]
    out = run_observer(design, np.full(n, bias), np.zeros(n))
    # Eq. (A6): [eps_d, eps_v] = (1/k2) [1, k1] eta_a, here eps = true - estimate, eta_a = -bias
    np.testing.assert_allclose(
        -out["displacement"][-1],
        -bias / k2,
        rtol=1e-6,
        atol=0,
        err_msg="steady displacement error (A6) [m]",
    )
    np.testing.assert_allclose(
        -out["velocity"][-1],
        -bias * k1 / k2,
        rtol=1e-6,
        atol=0,
        err_msg="steady velocity error (A6) [m/s]",
    )


def test_measured_velocity_channel_is_used():
    x, v, a = kinematics()
    rec = Recording.from_arrays(sample_rate=FS, force=x, displacement=x, velocity=v, acceleration=a)
    states = estimate_states(rec, "observer", test_frequency=3 * F_TEST)
    assert states.channels == ("displacement", "velocity", "acceleration")
    sl = slice(states.settle_samples, -1)
    np.testing.assert_allclose(
        states.velocity[sl], v[sl], rtol=0, atol=2e-5 * np.abs(v).max(), err_msg="velocity [m/s]"
    )


def test_explicit_gains_and_bad_gains():
    design = observer_gains(F_TEST, FS, gains=[300.0, 3e4, 1e6])
    np.testing.assert_allclose(
        design.gains[:, 0], [300.0, 3e4, 1e6], rtol=0, atol=0, err_msg="explicit gains kept"
    )
    with pytest.raises(InputError, match="unstable"):
        observer_gains(F_TEST, FS, gains=[-1.0, 1.0, 1.0])
    with pytest.raises(InputError, match="shape"):
        observer_gains(F_TEST, FS, gains=[1.0, 2.0])


def test_observer_needs_acceleration_and_displacement():
    x, _, _ = kinematics(200)
    rec = Recording.from_arrays(sample_rate=FS, force=x, displacement=x)
    with pytest.raises(InputError, match="acceleration and displacement"):
        estimate_states(rec, "observer")
