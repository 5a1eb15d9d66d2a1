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
# what the plain stepwise BIC search (before the relevance rule of issue 14) chose on the
# estimation data with `--fit-mass --objective displacement`, kept as a fixed term list;
# benchmarks/silverbox.py runs today's `--terms auto` itself. Shapes held
AUTO_TERMS = "k1,k2,k3,k5,b1,b2,b3,k_db,b_db,g,f_s,f_f_pos,f_f_neg"
AUTO_SHAPES = ("--shape", "x_db=0.08701623673935228", "--shape", "v_s=40.90432924684168")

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


def _linear_record(roles=("force", "displacement")):
    """Periodic multisine response of a linear oscillator (steady state, 4 periods)."""
    fs, period = 500.0, 2000
    rng = np.random.default_rng(5)
    lines = np.arange(4, 240)  # 1-60 Hz
    t = np.arange(5 * period) / fs
    force = np.cos(np.outer(t, 2 * np.pi * lines * fs / period) + rng.uniform(0, 6.3, lines.size))
    force = force.sum(axis=1)
    values = {"k1": 4e4, "b1": 8.0}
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
def test_displacement_objective_through_the_cli_meets_the_floors(tmp_path):
    """Issue 15's floors: full arrow <= 0.45 mV, the other two <= 0.3 mV."""
    errors = _cli_errors(tmp_path, "--objective", "displacement", *AUTO_SHAPES, terms=AUTO_TERMS)
    assert errors["arrow"] <= 0.45e-3, errors
    assert errors["arrow_no_extrapolation"] <= 0.3e-3, errors
    assert errors["multisine_test"] <= 0.3e-3, errors


@needs_data
def test_displacement_objective_beats_the_equation_objective_on_a_small_term_set(tmp_path):
    errors = _cli_errors(tmp_path, "--objective", "displacement")
    assert errors["arrow"] <= 0.45e-3, errors  # 1.475 mV with the equation objective
    assert errors["arrow_no_extrapolation"] <= 0.35e-3, errors


@needs_data
@pytest.mark.slow
def test_refined_displacement_objective_meets_the_floors(tmp_path):
    """Issue 15's refined floors: every test set <= 0.30 mV."""
    errors = _cli_errors(
        tmp_path,
        "--objective",
        "displacement",
        "--refine",
        "simulation",
        *AUTO_SHAPES,
        terms=AUTO_TERMS,
    )
    assert errors["arrow"] <= 0.30e-3, errors
    assert errors["arrow_no_extrapolation"] <= 0.3e-3, errors
    assert errors["multisine_test"] <= 0.3e-3, errors


def test_displacement_objective_refuses_a_map_fit():
    from forcestate.pipeline import identify

    recording, _ = _linear_record()
    with pytest.raises(InputError, match="samples"):
        identify(recording, mass=1.5, terms="k1,b1", objective="displacement", fit_on="map")
    with pytest.raises(InputError, match="objective"):
        identify(recording, mass=1.5, terms="k1,b1", objective="force")
