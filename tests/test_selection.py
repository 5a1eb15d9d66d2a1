"""Automatic term selection: the relevance rule, memory only across records, the CLI."""

from __future__ import annotations

import numpy as np
import pytest

from forcestate.excitation import modulated_sine
from forcestate.fit.linear import breakaway_samples
from forcestate.fit.scorer import autocorrelation_time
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


def _geyer_by_loops(series):
    """Geyer's initial positive sequence from autocovariances summed lag by lag."""
    r = series - series.mean()
    acov0 = r @ r
    tau = -1.0
    for start in range(0, r.size - 1, 2):
        pair = (r[: r.size - start] @ r[start:] + r[: r.size - start - 1] @ r[start + 1 :]) / acov0
        if pair <= 0:
            break
        tau += 2.0 * pair
    return max(tau, 1.0)


@pytest.mark.parametrize("rho", [0.3, 0.8, 0.99], ids=["short", "medium", "long"])
def test_autocorrelation_time_equals_the_lag_by_lag_sum(rho):
    """Both routes of autocorrelation_time (direct lags; the FFT past DIRECT_LAGS, which
    an AR(1) with rho = 0.99, tau = 199, needs) against the textbook loop."""
    from forcestate.fit import scorer

    rng = np.random.default_rng(2)
    white = rng.standard_normal(20000)
    ar = np.empty_like(white)
    ar[0] = white[0]
    for i in range(1, ar.size):
        ar[i] = rho * ar[i - 1] + white[i]
    np.testing.assert_allclose(
        scorer.autocorrelation_time(ar),
        _geyer_by_loops(ar),
        rtol=1e-10,
        atol=0,
        err_msg=f"tau of an AR(1), rho = {rho} [samples]",
    )
    if rho > 0.9:  # the sequence runs past the direct lags
        assert _geyer_by_loops(ar) > 2 * scorer.DIRECT_LAGS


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


def test_block_statistics_scorer_matches_a_direct_least_squares_fit():
    from forcestate.fit.scorer import _Scorer

    rng = np.random.default_rng(4)
    n = 4000
    x = np.sin(np.linspace(0, 30, n))
    target = 3 * x + 0.5 * x**3 + 0.01 * rng.standard_normal(n)
    columns = {"k1": x, "k3": x**3, "b1": np.cos(np.linspace(0, 30, n))}

    def build(names, _shape):
        return np.column_stack([columns[name] for name in names])

    scorer = _Scorer(build, target, None, {}, ("k1", "k3", "b1"))
    rss, _, _ = scorer.fit(("k1", "k3", "b1"), {}, base=("k1",))
    residual = scorer.residual(("k1", "k3", "b1"), {})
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


@pytest.mark.slow  # ~30-45 s; the noise-free sticking joint below runs the same path in make test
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


def test_noise_free_sticking_joint_keeps_its_stribeck_excess_mass_given_and_fitted():
    # noise-free, sigma_v is a rounding error: sticks are found below 3e-3 of the peak
    # speed (the resolution floor), and their breakaway rows carry f_s, in both modes
    excitation = modulated_sine(10.0, 100.0, 60, 2000.0)
    truth = {"k1": 1e5, "f_f": 11.9, "f_s": 37.0, "v_s": 0.009}
    sim = simulate(truth, 0.9, excitation.force, excitation.sample_rate)
    recording = measure(sim)
    for kwargs in ({"mass": 0.9}, {"fit_mass": True}):
        result = identify(recording, terms="auto", **kwargs)
        assert set(result.model.terms) == {"k1", "f_f", "f_s"}, (kwargs, result.selection.path)
        assert any(step.startswith("stick rows") for step in result.selection.path), kwargs


# ~40 s each; the fitted mass in make test-all (slow)
@pytest.mark.parametrize("fit_mass", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_chosen_terms_are_fitted_exactly_as_if_given(fit_mass):
    # a friction joint with a Stribeck shape: auto's mask (wider guard, the library's
    # sign-velocity cut) must not leak into the final fit of the chosen set
    excitation = modulated_sine(10.0, 100.0, 60, 2000.0)
    truth = {"k1": 1e5, "b1": 20.0, "f_f": 11.9, "f_s": 37.0, "v_s": 0.009}
    sim = simulate(truth, 0.9, excitation.force, excitation.sample_rate)
    recording = measure(
        sim,
        noise={"force": 0.005, "acceleration": 0.005, "displacement": 0.005},
        rng=np.random.default_rng(3),
    )
    mass = {"fit_mass": True} if fit_mass else {"mass": 0.9}
    auto = identify(recording, terms="auto", **mass)
    chosen = [t for t in auto.model.terms]
    given = identify(recording, terms=chosen, **mass)
    assert np.array_equal(auto.used, given.used), "auto's final fit used another sample mask"
    for name, parameter in given.model.parameters.items():
        np.testing.assert_allclose(
            auto.model.parameters[name].value,
            parameter.value,
            rtol=1e-10,
            atol=0.0,
            err_msg=f"{name}: auto's value differs from the run with the terms given",
        )
        if parameter.stderr is not None:
            np.testing.assert_allclose(
                auto.model.parameters[name].stderr,
                parameter.stderr,
                rtol=1e-10,
                atol=0.0,
                err_msg=f"{name}: auto's standard error differs from the given run's",
            )
    np.testing.assert_allclose(
        auto.model.mass.value, given.model.mass.value, rtol=1e-10, atol=0.0, err_msg="mass [kg]"
    )


def test_relevance_effect_matches_a_direct_refit():
    # unique force = sqrt((RSS without - RSS with) / n) / RMS F_T, computed here directly
    from forcestate.fit.relevance import Rows, evidence, halves_of

    rng = np.random.default_rng(11)
    n = 6000
    t = np.linspace(0, 60, n)
    x, v = np.sin(t), np.cos(t)
    design = np.column_stack([x, v, x**3, np.sign(v)])
    target = 100 * x + 3 * v + 2 * x**3 + 0.2 * rng.standard_normal(n)  # no friction
    rows = Rows(halves_of(np.arange(n)), None)
    full = np.linalg.lstsq(design, target, rcond=None)[0]
    rss = np.sum((target - design @ full) ** 2)
    for j, relevant in ((1, True), (2, True), (3, False)):
        rest = np.delete(design, j, axis=1)
        rss_rest = np.sum((target - rest @ np.linalg.lstsq(rest, target, rcond=None)[0]) ** 2)
        expected = np.sqrt((rss_rest - rss) / n) / np.sqrt(np.mean(target**2))
        found = evidence(design, target, [j], rows)
        np.testing.assert_allclose(
            found.effect, expected, rtol=1e-8, atol=1e-12, err_msg=f"unique force of {j}"
        )
        assert found.relevant == relevant, (j, found.failed)


def test_mass_test_rejects_a_term_a_mass_error_would_make():
    # x = sin t + 0.5 sin 3t, x'' = -sin t - 4.5 sin 3t: a 2 % error of M = 100 kg puts
    # a force of amplitude 9 on sin 3t, more than twice the 8 sin 3t term carries
    from forcestate.fit.relevance import Rows, evidence, halves_of

    n = 8000
    t = np.linspace(0, 80 * np.pi, n, endpoint=False)
    x = np.sin(t) + 0.5 * np.sin(3 * t)
    acceleration = -np.sin(t) - 4.5 * np.sin(3 * t)
    column = np.sin(3 * t)
    rng = np.random.default_rng(3)
    target = 1000 * x + 8 * column + 0.01 * rng.standard_normal(n)
    design = np.column_stack([x, column])
    mass_force = 0.02 * 100.0 * acceleration
    verdict = evidence(design, target, [1], Rows(halves_of(np.arange(n)), mass_force))
    unique = column - x * (x @ column) / (x @ x)
    expected = abs(unique @ mass_force) / np.linalg.norm(unique) / np.sqrt(n)
    expected /= np.sqrt(np.mean((target) ** 2))
    np.testing.assert_allclose(
        verdict.mass_effect, expected, rtol=1e-6, atol=0.0, err_msg="mass-error force"
    )
    assert verdict.failed == ("mass",), verdict
    clean = evidence(design, target, [1], Rows(halves_of(np.arange(n)), 0.1 * mass_force))
    assert clean.relevant, clean


def test_single_record_never_offers_memory():
    from forcestate.errors import InputError

    excitation = modulated_sine(2.0, 100.0, 30, 200.0)
    truth = {"k1": 1e5, "b1": 5.0, "kappa": 2e4, "p": 2 * np.pi}
    sim = simulate(truth, 0.1, excitation.force, excitation.sample_rate)
    recording = measure(sim)
    result = identify(recording, mass=0.1, terms="auto")
    assert "kappa" not in result.model.terms
    assert "kappa" not in result.to_dict()["selection"]["library"]
    with pytest.raises(InputError, match="memory"):
        identify(recording, mass=0.1, terms="auto", library=("k1", "b1", "kappa"))


def test_auto_on_several_seeds_with_every_number_shown():
    excitation = modulated_sine(10.0, 100.0, 40, 1000.0)
    truth = {"k1": 1e5, "b1": 60.0, "k3": 3e10}
    for seed in (21, 22):
        sim = simulate(truth, 0.9, excitation.force, excitation.sample_rate)
        noise = {"force": 0.01, "acceleration": 0.01, "displacement": 0.01}
        recording = measure(sim, noise=noise, rng=np.random.default_rng(seed))
        result = identify(recording, mass=0.9, terms="auto")
        assert set(result.model.terms) == set(truth), (seed, result.selection.path)
        scores = result.to_dict()["selection"]["scores"]
        for name in truth:
            assert scores[name]["relevant"] and scores[name]["stable_on_halves"] == [True, True]
            lo, hi = scores[name]["ci95"][0]
            assert lo * hi > 0, f"{name} interval contains zero"
        assert not any(s["relevant"] for n, s in scores.items() if n not in truth)
        assert not [w for w in result.warnings if "interval contains zero" in w]
        for name in truth:  # the final fit's own interval (shape parameters refitted)
            lo, hi = result.parameters[name].ci95
            assert lo * hi > 0, f"{name}: final interval [{lo}, {hi}] contains zero"
        given = identify(recording, mass=0.9, terms=",".join(truth))
        for name, value in truth.items():  # the same tolerance as with the terms given
            np.testing.assert_allclose(
                result.model.values()[name],
                given.model.values()[name],
                rtol=3 * given.parameters[name].stderr / abs(value),
                atol=0.0,
                err_msg=f"{name}: auto against the terms given",
            )


@pytest.mark.slow  # 60-100 s: three records selected jointly, with the report and plots
def test_cli_auto_fit_mass_report_plots_json(tmp_path):
    # the run that failed with "a memory term needs the sample rate"
    import json

    from forcestate.cli import main

    for f in (5.0, 10.0, 20.0):
        out = tmp_path / f"rec{f:g}.csv"
        code = main(
            [
                "simulate", "--mass", "0.9", "--term", "k1=1e5", "--term", "b1=40",
                "--term", "k3=3e10", "--term", "f_f=4", "--frequency", str(f),
                "--amplitude", "100", "--cycles", "20", "--noise", "0.01",
                "--seed", str(int(f)), "--out", str(out), "--quiet",
            ]
        )  # fmt: skip
        assert code == 0
    single = [str(tmp_path / "rec10.csv")]
    joint = [str(tmp_path / f"rec{f:g}.csv") for f in (5.0, 10.0, 20.0)]
    for k, files in enumerate((single, joint)):
        args = [
            "identify", *files, "--fit-mass", "--terms", "auto", "--quiet",
            "--json", str(tmp_path / f"r{k}.json"), "--report", str(tmp_path / f"r{k}.html"),
            "--plots", str(tmp_path / f"plots{k}"),
        ]  # fmt: skip
        assert main(args) == 0
        data = json.loads((tmp_path / f"r{k}.json").read_text())
        assert "kappa" not in data["terms"], data["selection"]["path"]
        assert "selection" in data and data["selection"]["scores"]
        html = (tmp_path / f"r{k}.html").read_text()
        assert "unique F" in html
        assert any((tmp_path / f"plots{k}").glob("*.png"))
    assert len(data["records"]) == 3


@pytest.mark.slow
def test_joint_fit_finds_memory_across_three_frequencies():
    from forcestate.multirecord import identify_joint

    truth = {"k1": 1e5, "b1": 5.0, "kappa": 2e4, "p": 2 * np.pi}  # corner 1 Hz
    records = []
    for k, f in enumerate((0.2, 2.0, 20.0)):
        excitation = modulated_sine(f, 100.0, 30, 100 * f)
        sim = simulate(truth, 0.1, excitation.force, excitation.sample_rate)
        noise = {"force": 0.005, "acceleration": 0.005, "displacement": 0.005}
        records.append(measure(sim, noise=noise, rng=np.random.default_rng(k)))
    result = identify_joint(records, mass=0.1)
    assert set(result.model.terms) == {"k1", "b1", "kappa"}, result.selection.path
    values = result.model.values()
    for name in ("kappa", "p"):
        np.testing.assert_allclose(values[name], truth[name], rtol=0.02, atol=0.0, err_msg=name)
    plain = {"k1": 1e5, "b1": 20.0, "k3": 3e10}
    records = []
    for k, f in enumerate((2.0, 5.0, 10.0)):
        excitation = modulated_sine(f, 100.0, 30, 100 * f)
        sim = simulate(plain, 0.9, excitation.force, excitation.sample_rate)
        noise = {"force": 0.005, "acceleration": 0.005, "displacement": 0.005}
        records.append(measure(sim, noise=noise, rng=np.random.default_rng(10 + k)))
    result = identify_joint(records, mass=0.9)
    assert "kappa" not in result.model.terms, result.selection.path


@pytest.mark.slow
def test_independent_battery_at_reduced_size(tmp_path, monkeypatch):
    import importlib
    from pathlib import Path

    folder = Path(__file__).parent.parent / "benchmarks"
    monkeypatch.syspath_prepend(str(folder))
    battery = importlib.import_module("selection")
    monkeypatch.setattr(battery, "NOISE_LEVELS", (0.0, 0.015))
    rows = battery.run_independent(joints=4, seed=99)
    exact = [r["exact"] for r in rows if not r["fit_mass"]]  # mass given
    assert sum(exact) >= 0.75 * len(exact), [(r["true"], r["chosen"]) for r in rows]
