"""The paper's estimation filter (Eqs. 7-11, A1-A9)."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from forcestate.errors import InputError
from forcestate.estimation import estimate_states, observer_gains, run_observer
from forcestate.excitation import modulated_sine
from forcestate.pipeline import identify
from forcestate.recording import Recording
from forcestate.simulate import simulate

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
    with pytest.raises(InputError, match=r"3 values k1,k2,k3 .*; 2 values given"):
        observer_gains(F_TEST, FS, gains=[1.0, 2.0])


def test_observer_needs_acceleration_and_displacement():
    x, _, _ = kinematics(200)
    rec = Recording.from_arrays(sample_rate=FS, force=x, displacement=x)
    with pytest.raises(InputError, match="acceleration and displacement"):
        estimate_states(rec, "observer")


def _paper_sigma_omega(f_max=F_TEST, fs=FS):
    return np.log(20.0) / (20.0 / fs), 3 * 2 * np.pi * f_max


def test_velocity_channel_gains_keep_the_papers_poles_each_channel_its_own_state():
    """With x'_m the velocity loop is the paper's two-state filter one integration up and
    the displacement loop decays at sigma: the displacement-only design's poles, and no
    velocity innovation drives the displacement (the replaced place_poles design fed it in
    with a gain of -66, which moved the estimate by a third of its amplitude at a stick)."""
    sigma, omega = _paper_sigma_omega()
    design = observer_gains(F_TEST, FS, outputs=("displacement", "velocity"))
    np.testing.assert_allclose(
        design.gains,
        [[sigma, 0.0], [0.0, 2 * sigma], [0.0, sigma**2 + omega**2]],
        rtol=1e-12,
        atol=0,
        err_msg="gains K (rows x, x', eta; columns x_m, x'_m)",
    )
    single = observer_gains(F_TEST, FS)
    np.testing.assert_allclose(
        np.sort_complex(design.poles),
        np.sort_complex(single.poles),
        rtol=1e-9,
        atol=0,
        err_msg="error-dynamics poles [1/s] equal the displacement-only design's",
    )
    plain = observer_gains(F_TEST, FS, augmented=False, outputs=("displacement", "velocity"))
    np.testing.assert_allclose(
        plain.gains, [[sigma, 0.0], [0.0, sigma]], rtol=1e-12, atol=0, err_msg="no bias state"
    )


def test_velocity_channel_removes_a_constant_accelerometer_bias():
    x, v, a = kinematics()
    bias = 0.05 * np.sqrt(np.mean(a**2))
    design = observer_gains(3 * F_TEST, FS, outputs=("displacement", "velocity"))
    out = run_observer(design, a + bias, x, v)
    sl = slice(design.settle_samples, -1)
    np.testing.assert_allclose(
        out["bias"][sl], -bias, rtol=0, atol=3e-4 * np.abs(a).max(), err_msg="bias [m/s^2]"
    )
    for name, true, tolerance in (("displacement", x, 1e-5), ("velocity", v, 2e-5)):
        np.testing.assert_allclose(
            out[name][sl],
            true[sl],
            rtol=0,
            atol=tolerance * np.abs(true).max(),
            err_msg=f"{name} with x_m and x'_m (no steady-state error from the bias)",
        )


CUBIC_COULOMB = {"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10, "f_f": 5.0}
MASS = 0.9  # [kg]


def coulomb_joint_by_solve_ivp(values, mass, frequency, amplitude, cycles, fs):
    """Independent generator of M x'' + b1 x' + k1 x + k3 x^3 + f_f sign(x') = F(t), the
    modulated sine F = A sin(pi t / T) sin(2 pi f t): scipy's DOP853 (rtol 1e-10) from one
    velocity zero to the next, with exact sticking in between (the joint stays at rest
    while |F - k1 x - k3 x^3| <= f_f; events at x' = 0 and at break-away).  Returns the
    force [N], displacement [m], velocity [m/s] and acceleration [m/s^2] at the samples."""
    k1, b1, k3, f_f = (values[n] for n in ("k1", "b1", "k3", "f_f"))
    duration = cycles / frequency
    time = np.arange(round(duration * fs) + 1) / fs

    def force(t):
        return (
            amplitude
            * np.sin(np.pi * np.clip(t / duration, 0, 1))
            * np.sin(2 * np.pi * frequency * t)
        )

    def spring(x):
        return k1 * x + k3 * x**3

    x_s, v_s, direction = np.zeros(time.size), np.zeros(time.size), np.zeros(time.size)
    start, x0, sliding = 0.0, 0.0, 0
    while start < duration:
        if sliding == 0:  # stuck at x0 until the net force exceeds the friction level

            def breakaway(t, _y, x0=x0):
                return abs(force(t) - spring(x0)) - f_f

            breakaway.terminal, breakaway.direction = True, 1
            run = solve_ivp(
                lambda t, y: [0.0], (start, duration), [0.0], events=breakaway, max_step=1e-3
            )
            inside = (time >= start) & (time <= run.t[-1])
            x_s[inside] = x0
            if run.status != 1:
                break
            start = run.t_events[0][0]
            sliding = 1 if force(start) > spring(x0) else -1
            continue

        def rhs(t, y, s=sliding):
            return [y[1], (force(t) - spring(y[0]) - b1 * y[1] - f_f * s) / mass]

        def stop(_t, y):
            return y[1]

        stop.terminal, stop.direction = True, -sliding
        run = solve_ivp(
            rhs,
            (start, duration),
            [x0, 0.0],
            method="DOP853",
            rtol=1e-10,
            atol=1e-14,
            max_step=1e-3,
            events=stop,
            dense_output=True,
        )
        inside = (time > start) & (time <= run.t[-1])
        if inside.any():
            x_s[inside], v_s[inside] = run.sol(time[inside])
            direction[inside] = sliding
        if run.status != 1:
            break
        start, x0 = run.t_events[0][0], run.y_events[0][0][0]
        net = force(start) - spring(x0)
        sliding = int(np.sign(net)) if abs(net) > f_f else 0
    applied = force(time)
    acceleration = (applied - spring(x_s) - b1 * v_s - f_f * direction) / mass
    acceleration[direction == 0] = 0.0
    return applied, x_s, v_s, acceleration


def _simulated_joint():
    ex = modulated_sine(F_TEST, 100.0, 100, FS)
    sim = simulate(CUBIC_COULOMB, MASS, ex.force, ex.sample_rate)
    return ex.force, sim.displacement, sim.velocity, sim.acceleration


def _independent_joint():
    return coulomb_joint_by_solve_ivp(CUBIC_COULOMB, MASS, F_TEST, 100.0, 30, FS)


def _with_and_without_velocity(force, x, v, a):
    common = {"sample_rate": FS, "force": force, "acceleration": a, "displacement": x}
    return Recording.from_arrays(**common, velocity=v), Recording.from_arrays(**common)


@pytest.mark.parametrize("generator", [_simulated_joint, _independent_joint])
def test_a_velocity_channel_does_not_degrade_the_observer(generator):
    """Noise-free cubic + Coulomb joint, states and parameters with and without x'_m.

    The replaced design: displacement error 11 % RMS with the velocity (0.17 % without),
    k3 45 % and b1 67 % off; now the displacement error is the same and every parameter
    within 1 % (b1 2 %) of the truth, as without the velocity."""
    force, x, v, a = generator()
    with_velocity, without = _with_and_without_velocity(force, x, v, a)
    inner = slice(300, -300)
    errors = {}
    for label, record in (("with", with_velocity), ("without", without)):
        states = estimate_states(record, "observer")
        errors[label] = {
            name: np.sqrt(np.mean((getattr(states, name) - true)[inner] ** 2))
            / np.sqrt(np.mean(true**2))
            for name, true in (("displacement", x), ("velocity", v))
        }
        fit = identify(record, mass=MASS, terms="k1,b1,k3,f_f", estimator="observer")
        for name, true in CUBIC_COULOMB.items():
            bound = 2e-2 if name == "b1" else 1e-2
            np.testing.assert_allclose(
                fit.model.parameters[name].value,
                true,
                rtol=bound,
                atol=0,
                err_msg=f"{name}, {label} the velocity channel ({generator.__name__})",
            )
    for name in ("displacement", "velocity"):
        np.testing.assert_array_less(
            errors["with"][name],
            1.1 * errors["without"][name],
            err_msg=f"relative RMS {name} error with x'_m against without ({generator.__name__})",
        )
