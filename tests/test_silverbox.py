"""Spectral states, the displacement objective and the Silverbox floors through the CLI.

The Silverbox tests skip without the shared data folder.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from forcestate.errors import InputError
from forcestate.estimation import estimate_states
from forcestate.estimation.spectral import default_estimator, spectral_states
from forcestate.fit.objective import compliance_weighted_fit
from forcestate.recording import Recording
from forcestate.simulate import simulate
from forcestate.studies.silverbox import load_silverbox, silverbox_segments, write_segment

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "silverbox" / "SNLS80mV.mat"
TERMS = "preload,k1,b1,k2,k3"

needs_data = pytest.mark.skipif(
    not DATA.is_file(), reason=f"Silverbox data not found at {DATA} (shared/data beside the repo)"
)


def test_split_follows_the_readme():
    segments = silverbox_segments()
    assert segments["arrow"] == (100, 40575)
    assert segments["arrow_no_extrapolation"] == (100, 32100)
    assert segments["estimation"] == (40650, 40650 + int(0.75 * 86750))
    assert segments["multisine_test"] == (segments["estimation"][1], 127400)


def test_missing_file_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_silverbox(tmp_path / "none.mat")


def test_spectral_states_differentiate_a_sine():
    fs, n = 610.0, 8000
    t = np.arange(n) / fs
    w = 2 * np.pi * 61.0  # exactly periodic in the record: 800 periods
    states = spectral_states(np.sin(w * t), fs, cutoff=250.0, edge_samples=100)
    np.testing.assert_allclose(
        states.velocity, w * np.cos(w * t), rtol=0, atol=1e-9 * w, err_msg="velocity"
    )
    np.testing.assert_allclose(
        states.acceleration,
        -(w**2) * np.sin(w * t),
        rtol=0,
        atol=1e-8 * w**2,
        err_msg="acceleration",
    )


def _linear_record(roles=("force", "displacement"), damping=8.0):
    """Periodic multisine response of a linear oscillator (steady state, 4 periods)."""
    fs, period = 500.0, 2000
    rng = np.random.default_rng(5)
    lines = np.arange(4, 240)  # 1-60 Hz
    t = np.arange(5 * period) / fs
    force = np.cos(np.outer(t, 2 * np.pi * lines * fs / period) + rng.uniform(0, 6.3, lines.size))
    force = force.sum(axis=1)
    values = {"k1": 4e4, "b1": damping}
    sim = simulate(values, 1.5, force, fs, interpolation="bandlimited")
    keep = slice(period, None)  # the transient from rest is gone after one period
    data = {role: getattr(sim, role)[keep] for role in roles}
    return Recording.from_arrays(sample_rate=fs, **data), values


def test_spectral_is_the_default_only_for_displacement_only_records():
    displacement_only, _ = _linear_record()
    with_acceleration, _ = _linear_record(("force", "displacement", "acceleration"))
    assert default_estimator(displacement_only, "displacement") == "spectral"
    assert default_estimator(displacement_only, "equation") == "smoother"
    assert default_estimator(with_acceleration, "displacement") == "smoother"


def test_compliance_weighted_fit_recovers_an_exact_linear_model():
    """When the model class is exact, the weighting cannot move the solution."""
    recording, _ = _linear_record()
    states = estimate_states(recording, "spectral", cutoff=70.0, edge_samples=200)
    model, _ = compliance_weighted_fit(recording.force, states, "k1,b1")
    np.testing.assert_allclose(model.mass.value, 1.5, rtol=1e-4, err_msg="mass [kg]")
    np.testing.assert_allclose(model.parameters["k1"].value, 4e4, rtol=1e-4, err_msg="k1 [N/m]")
    np.testing.assert_allclose(model.parameters["b1"].value, 8.0, rtol=1e-3, err_msg="b1 [N s/m]")
    fixed, _ = compliance_weighted_fit(recording.force, states, "k1,b1", mass=1.5)
    assert fixed.mass.fixed
    np.testing.assert_allclose(fixed.parameters["k1"].value, 4e4, rtol=1e-4, err_msg="k1, M fixed")


def test_displacement_objective_needs_k1_b1_only_for_its_filter():
    recording, _ = _linear_record()
    states = estimate_states(recording, "spectral", cutoff=70.0, edge_samples=200)
    model, _ = compliance_weighted_fit(recording.force, states, "k1,b1,k3")
    np.testing.assert_allclose(model.parameters["k3"].value, 0.0, atol=1e-2 * 4e4 / 1e-4**2)
    with pytest.raises(InputError, match="iteration"):
        compliance_weighted_fit(recording.force, states, "k1,b1", iterations=0)


def test_selection_weighting_is_the_normalised_compliance():
    """The rows the displacement objective's selection sees: every column filtered by
    G(jw) / |G(0)| = k1 / (k1 + b1 jw - M w^2) of a linear fit (scipy.signal.freqs)."""
    from scipy.signal import freqs

    from forcestate.fit.objective import selection_weighting

    recording, values = _linear_record()
    states = estimate_states(recording, "spectral", cutoff=70.0, edge_samples=200)
    weighting = selection_weighting(states, recording.force)
    np.testing.assert_allclose(
        [weighting.linear["mass"], weighting.linear["k1"], weighting.linear["b1"]],
        [1.5, values["k1"], values["b1"]],
        rtol=1e-3,
        err_msg="linear fit the filter is made of (M [kg], k1 [N/m], b1 [N s/m])",
    )
    assert weighting.fft_length >= states.n_samples
    omega = 2 * np.pi * np.fft.rfftfreq(weighting.fft_length, 1 / states.sample_rate)
    lin = weighting.linear
    _, reference = freqs([lin["k1"]], [lin["mass"], lin["b1"], lin["k1"]], worN=omega)
    np.testing.assert_allclose(
        weighting.response, reference, rtol=1e-10, atol=0, err_msg="compliance response"
    )
    # for an exact linear model the filtered force G F / |G(0)| is k1 x: the weighted
    # residual is in force units of the displacement error
    displacement = states.displacement[weighting.positions]
    force = weighting(recording.force)
    np.testing.assert_allclose(
        force / lin["k1"],
        displacement,
        rtol=0,
        atol=2e-3 * np.max(np.abs(displacement)),
        err_msg="G F / |G(0)| against k1 x [m]",
    )
    assert weighting.positions[0] >= states.settle_samples
    with pytest.raises(InputError, match="samples"):
        weighting(recording.force[:-1])


def test_padded_weighting_equals_the_circular_filter_inside_the_edges():
    """The zero-padded fast FFT changes only the transients the edges leave out: against
    the plain circular filter of the record's own (slow) length, on the kept rows."""
    from dataclasses import replace

    from forcestate.fit.objective import _linear_filter, selection_weighting

    recording, _ = _linear_record(damping=80.0)  # compliance decay time: 19 samples
    cut = Recording.from_arrays(  # 7994 = 2 x 3997: no fast FFT length
        sample_rate=recording.sample_rate,
        force=recording.force[:7994],
        displacement=recording.displacement[:7994],
    )
    states = estimate_states(cut, "spectral", cutoff=70.0, edge_samples=200)
    padded = selection_weighting(states, cut.force)
    assert padded.fft_length > states.n_samples
    omega = 2 * np.pi * np.fft.rfftfreq(states.n_samples, 1 / states.sample_rate)
    circular = replace(
        padded,
        response=_linear_filter(padded.linear, padded.linear["mass"], omega),
        fft_length=states.n_samples,
    )
    for name, column in (("force", cut.force), ("x^3", states.displacement**3)):
        reference = circular(column)
        np.testing.assert_allclose(
            padded(column),
            reference,
            rtol=0,
            # both transients die as exp(-edge / 19 samples), about 3e-5 at the first row kept
            atol=1e-4 * np.max(np.abs(reference)),
            err_msg=f"weighted {name}",
        )


def _selection_with(effects: dict, chosen: tuple):
    from forcestate.fit.relevance import Evidence
    from forcestate.fit.selection import CandidateScore, Selection

    def score(name, effect, included):
        evidence = Evidence((1.0,), ((0.5, 1.5),), effect, None, 0.1, (True, True), ())
        return CandidateScore(name, included, 1.0, evidence)

    scores = tuple(
        score(n, e, n in chosen or n.split("+")[0] in chosen) for n, e in effects.items()
    )
    return Selection(chosen, {}, 0.0, 100.0, 1.0, scores, (), tuple(chosen))


def test_holdout_ladder_drops_the_weakest_moves_down_to_the_default_floor():
    from forcestate.fit.objective import holdout_ladder

    effects = {"k1": 0.5, "k3": 0.01, "k2": 4e-4, "f_f_pos+f_f_neg": 2e-4, "b1": 0.3, "g": 1e-3}
    selection = _selection_with(effects, ("k1", "k2", "k3", "b1", "g", "f_f_pos", "f_f_neg"))
    ladder = holdout_ladder(selection, 2e-3)
    assert ladder == (
        ("k1", "k2", "k3", "b1", "g", "f_f_pos", "f_f_neg"),
        ("k1", "k2", "k3", "b1", "g"),
        ("k1", "k3", "b1", "g"),
        ("k1", "k3", "b1"),
    )


def test_holdout_keeps_the_smallest_set_within_one_percent():
    from forcestate.fit.objective import smallest_within

    assert smallest_within([0.2207, 0.2208, 0.2236, 0.2345, 39.8]) == 1
    assert smallest_within([0.223, 0.234, 0.296, 0.357]) == 0
    assert smallest_within([np.inf, 0.3, 0.301]) == 2
    assert smallest_within([np.inf, np.inf]) == 0  # nothing simulates: the proposal stands


def test_holdout_errors_prefer_the_true_terms():
    """A linear record: k1, b1 simulate the hold-out to a tiny error, k1 alone cannot."""
    from forcestate.fit.objective import holdout_errors

    recording, _ = _linear_record()
    states = estimate_states(recording, "spectral", cutoff=70.0, edge_samples=200)
    right, wrong = holdout_errors(recording, recording.force, states, [("k1", "b1"), ("k1",)])
    scale = np.sqrt(np.mean(recording.displacement**2))
    assert right < 1e-3 * scale, (right, scale)
    assert wrong > 10 * right, (right, wrong)


@pytest.mark.parametrize("fit_mass", [True, False])
def test_terms_auto_with_the_displacement_objective_finds_a_duffing_joint(fit_mass):
    """Weighted selection then the hold-out: k1, b1, k3 of a noise-free Duffing record
    (displacement only), the hold-out table in the options, mass fitted or given."""
    from forcestate.pipeline import identify

    fs, period = 500.0, 2000
    rng = np.random.default_rng(7)
    lines = np.arange(4, 240)
    t = np.arange(5 * period) / fs
    force = np.cos(np.outer(t, 2 * np.pi * lines * fs / period) + rng.uniform(0, 6.3, lines.size))
    force = 3.0 * force.sum(axis=1) / np.sqrt(lines.size)
    truth = {"k1": 4e4, "b1": 8.0, "k3": 4e9}
    sim = simulate(truth, 1.5, force, fs, interpolation="bandlimited")
    keep = slice(period, None)
    recording = Recording.from_arrays(
        sample_rate=fs, force=sim.force[keep], displacement=sim.displacement[keep]
    )
    mass = {"fit_mass": True} if fit_mass else {"mass": 1.5}
    result = identify(
        recording,
        terms="auto",
        objective="displacement",
        library=("k1", "k2", "k3", "b1", "b3"),
        uncertainty=False,
        **mass,
    )
    assert result.model.terms == ("k1", "k3", "b1"), result.options["holdout"]
    holdout = result.options["holdout"]
    assert tuple(holdout["terms"]) == result.model.terms
    assert holdout["candidates"][0]["terms"] == list(result.selection.terms)
    assert "* " in result.summary() and "free run on the last 20 %" in result.summary()
    values = result.model.values()
    for name, value in truth.items():
        np.testing.assert_allclose(values[name], value, rtol=2e-2, err_msg=name)


def test_cli_refuses_streaming_with_the_displacement_objective(tmp_path):
    from forcestate.cli import main

    recording, _ = _linear_record()
    path = tmp_path / "rec.csv"
    np.savetxt(
        path,
        np.column_stack([recording.time, recording.force, recording.displacement]),
        delimiter=",",
        header="time,force,displacement",
        comments="",
    )
    args = ["identify", str(path), "--mass", "1.5", "--terms", "k1,b1", "--quiet"]
    assert main([*args, "--objective", "displacement", "--chunk-size", "1000"]) == 2


def _cli_errors(tmp_path, *identify_options, terms=TERMS) -> dict:
    from forcestate.cli import main

    data = load_silverbox(DATA)
    for name in ("estimation", "arrow", "arrow_no_extrapolation", "multisine_test"):
        write_segment(data, name, tmp_path / f"{name}.csv")
    model = tmp_path / "model.json"
    command = ["identify", str(tmp_path / "estimation.csv"), "--fit-mass", "--terms", terms]
    assert main([*command, *identify_options, "--json", str(model), "--quiet"]) == 0
    out = {}
    for name in ("arrow", "arrow_no_extrapolation", "multisine_test"):
        sim = tmp_path / f"sim_{name}.csv"
        test = tmp_path / f"{name}.csv"
        simulate_args = ["--input", str(test), "--initial", "measured", "--out", str(sim)]
        assert main(["simulate", "--model", str(model), *simulate_args, "--quiet"]) == 0
        simulated = np.genfromtxt(sim, delimiter=",", names=True)["displacement"]
        measured = np.genfromtxt(test, delimiter=",", names=True)["displacement"]
        out[name] = float(np.sqrt(np.mean((simulated - measured) ** 2)))
    return out


@needs_data
@pytest.mark.slow
def test_terms_auto_with_the_displacement_objective_meets_the_floors(tmp_path):
    """Issue 15's floors through the CLI, terms chosen by ``--terms auto`` on the estimation
    data: displacement objective full arrow <= 0.45 mV, the other two <= 0.3 mV; the same
    terms (and shape values) refined by simulation error: every test set <= 0.30 mV."""
    import json

    errors = _cli_errors(tmp_path, "--objective", "displacement", terms="auto")
    assert errors["arrow"] <= 0.45e-3, errors
    assert errors["arrow_no_extrapolation"] <= 0.3e-3, errors
    assert errors["multisine_test"] <= 0.3e-3, errors
    chosen = json.loads((tmp_path / "model.json").read_text(encoding="utf-8"))
    assert "holdout" in chosen["options"], "the hold-out choice is recorded in the JSON"
    shapes = [
        x
        for name, p in chosen["parameters"].items()
        if name not in chosen["terms"]
        for x in ("--shape", f"{name}={p['value']!r}")
    ]
    refined = _cli_errors(
        tmp_path,
        "--objective",
        "displacement",
        "--refine",
        "simulation",
        *shapes,
        terms=",".join(chosen["terms"]),
    )
    assert refined["arrow"] <= 0.30e-3, refined
    assert refined["arrow_no_extrapolation"] <= 0.3e-3, refined
    assert refined["multisine_test"] <= 0.3e-3, refined


@needs_data
def test_displacement_objective_beats_the_equation_objective_on_a_small_term_set(tmp_path):
    errors = _cli_errors(tmp_path, "--objective", "displacement")
    assert errors["arrow"] <= 0.45e-3, errors  # 1.475 mV with the equation objective
    assert errors["arrow_no_extrapolation"] <= 0.35e-3, errors


def test_displacement_objective_refuses_a_map_fit():
    from forcestate.pipeline import identify

    recording, _ = _linear_record()
    with pytest.raises(InputError, match="samples"):
        identify(recording, mass=1.5, terms="k1,b1", objective="displacement", fit_on="map")
    with pytest.raises(InputError, match="objective"):
        identify(recording, mass=1.5, terms="k1,b1", objective="force")
