"""Automatic term selection by stepwise BIC."""

from __future__ import annotations

import numpy as np

from forcestate.excitation import modulated_sine
from forcestate.fit.linear import breakaway_samples
from forcestate.fit.selection import autocorrelation_time
from forcestate.pipeline import identify
from forcestate.simulate import measure, simulate


def test_autocorrelation_time():
    rng = np.random.default_rng(0)
    white = rng.standard_normal(20000)
    np.testing.assert_allclose(autocorrelation_time(white), 1.0, rtol=0.1, atol=0.0)
    ar = np.empty_like(white)
    ar[0] = 0.0
    for i in range(1, ar.size):
        ar[i] = 0.8 * ar[i - 1] + white[i]
    # tau = (1 + rho) / (1 - rho) = 9 for an AR(1)
    np.testing.assert_allclose(autocorrelation_time(ar), 9.0, rtol=0.2, atol=0.0)


def test_auto_picks_the_cubic_joint():
    excitation = modulated_sine(10.0, 100.0, 60, 2000.0)
    truth = {"k1": 1e5, "b1": 20.0, "k3": 3e10}
    sim = simulate(truth, 0.9, excitation.force, excitation.sample_rate)
    recording = measure(
        sim,
        noise={"force": 0.005, "acceleration": 0.005, "displacement": 0.005},
        rng=np.random.default_rng(0),
    )
    result = identify(recording, mass=0.9, terms="auto")
    assert set(result.model.terms) == set(truth)
    data = result.to_dict()
    assert set(data["terms"]) == set(truth)
    assert data["selection"]["scores"]["k3"]["included"]


def test_auto_with_a_fixed_deadband_joint_reports_scores():
    excitation = modulated_sine(8.0, 150.0, 30, 800.0)
    truth = {"k_db": 1.0e5, "x_db": 5.0e-4}
    sim = simulate(truth, 1.0, excitation.force, excitation.sample_rate)
    result = identify(measure(sim), mass=1.0, terms="auto")
    assert "k_db" in result.model.terms
    np.testing.assert_allclose(result.model.values()["x_db"], 5e-4, rtol=0.01, atol=0.0)
    assert "term selection" in result.selection.summary()


def test_preload_joint_is_not_given_the_asymmetric_friction_pair():
    # the pair f_f_pos, f_f_neg spans preload + f_f; with a preload alone the backward
    # step must reduce it to the preload (this joint took the pair before the fix)
    excitation = modulated_sine(10.0, 100.0, 60, 2000.0)
    truth = {"k1": 1.0e5, "preload": 6.17, "g": 8815.0}
    sim = simulate(truth, 0.9, excitation.force, excitation.sample_rate)
    recording = measure(
        sim,
        noise={"force": 0.005, "acceleration": 0.005, "displacement": 0.005},
        rng=np.random.default_rng(1003),
    )
    result = identify(recording, mass=0.9, terms="auto")
    assert set(result.model.terms) == set(truth), result.selection.path


def test_projection_scorer_matches_a_direct_least_squares_fit():
    from forcestate.fit.selection import _Scorer

    rng = np.random.default_rng(4)
    n = 4000
    x = np.sin(np.linspace(0, 30, n))
    target = 3 * x + 0.5 * x**3 + 0.01 * rng.standard_normal(n)
    columns = {"k1": x, "k3": x**3, "b1": np.cos(np.linspace(0, 30, n))}

    def build(names, _shape):
        return np.column_stack([columns[name] for name in names])

    scorer = _Scorer(build, target, None, {}, ("k1", "k3", "b1"))
    rss, _, residual = scorer.fit(("k1", "k3", "b1"), {}, base=("k1",))
    design = build(("k1", "k3", "b1"), {})
    direct = target - design @ np.linalg.lstsq(design, target, rcond=None)[0]
    np.testing.assert_allclose(rss, direct @ direct, rtol=1e-9, atol=0.0, err_msg="rss")
    np.testing.assert_allclose(residual, direct, rtol=0.0, atol=1e-10, err_msg="residual")


def test_breakaway_samples_finds_the_last_sample_of_each_stick():
    velocity = np.concatenate([np.full(20, 1.0), np.zeros(15), np.full(20, -1.0)])
    velocity = np.concatenate([velocity, np.zeros(3), np.full(20, 1.0)])  # a reversal
    used = np.abs(velocity) > 0.5
    index, direction = breakaway_samples(velocity, used, 0.01)
    np.testing.assert_array_equal(index, [34])
    np.testing.assert_array_equal(direction, [-1.0])


def test_breakaway_forces_give_the_stribeck_excess_of_a_sticking_joint():
    # the joint sticks most of the record and crosses v_s within about one sample:
    # the slipping samples alone carry almost no f_s, the breakaway forces do
    excitation = modulated_sine(10.0, 100.0, 60, 2000.0)
    truth = {"k1": 1e5, "f_f": 11.9, "f_s": 37.0, "v_s": 0.009}
    sim = simulate(truth, 0.9, excitation.force, excitation.sample_rate)
    recording = measure(
        sim,
        noise={"force": 0.005, "acceleration": 0.005, "displacement": 0.005},
        rng=np.random.default_rng(1015),
    )
    result = identify(recording, mass=0.9, terms="auto")
    assert set(result.model.terms) == {"k1", "f_f", "f_s"}
    assert any(step.startswith("stick rows") for step in result.selection.path)
