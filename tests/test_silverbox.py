"""The Silverbox benchmark floors (skipped without the shared data folder)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from forcestate.errors import InputError
from forcestate.refine import refine_simulation
from forcestate.studies.silverbox import (
    PUBLISHED_RMS_MV,
    default_cutoff,
    fit_equation_error,
    load_silverbox,
    select_silverbox_terms,
    silverbox_identification,
    silverbox_segments,
    simulation_errors,
    spectral_states,
)
from references import best_linear_approximation

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "silverbox" / "SNLS80mV.mat"
TERMS = "preload,k1,b1,k2,k3"
# the benchmark's selection library: issue 4's library without shape-parameter terms
SELECTION_LIBRARY = "preload,k1,k2,k3,k4,k5,b1,b2,b3,f_f,g,f_f_pos,f_f_neg"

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
    np.testing.assert_allclose(states.velocity, w * np.cos(w * t), rtol=0, atol=1e-9 * w)
    np.testing.assert_allclose(
        states.acceleration, -(w**2) * np.sin(w * t), rtol=0, atol=1e-8 * w**2
    )


@pytest.fixture(scope="module")
def estimation():
    if not DATA.is_file():
        pytest.skip(f"Silverbox data not found at {DATA}")
    data = load_silverbox(DATA)
    force, displacement = data.segment("estimation")
    cutoff = default_cutoff(force, data.sample_rate)
    states = spectral_states(displacement, data.sample_rate, cutoff=cutoff)
    return data, force, states, cutoff


@pytest.fixture(scope="module")
def fitted(estimation):
    data, force, states, cutoff = estimation
    model, _ = fit_equation_error(force, states, TERMS, cutoff=cutoff, weighting="compliance")
    return data, model


@needs_data
def test_bic_selection_with_the_mass_picks_a_hardening_cubic(estimation):
    _, force, states, cutoff = estimation
    selection = select_silverbox_terms(
        force, states, cutoff=cutoff, stride=4, library=SELECTION_LIBRARY
    )
    assert "k3" in selection.terms, selection.summary()
    model, _ = fit_equation_error(force, states, selection.terms, cutoff=cutoff)
    assert model.parameters["k3"].value > 0, model.parameters["k3"]
    assert model.mass.value > 0


@needs_data
def test_identification_for_the_report_carries_the_given_model(estimation):
    _, force, states, cutoff = estimation
    model, statistics = fit_equation_error(
        force, states, TERMS, cutoff=cutoff, weighting="compliance"
    )
    shown = silverbox_identification(force, states, model, statistics, cutoff=cutoff)
    assert shown.model is model and shown.fit is statistics
    keep = slice(states.settle_samples, states.n_samples - states.settle_samples)
    expected = default_lowpassed(force, states, cutoff) - model.mass.value * states.acceleration
    np.testing.assert_allclose(
        shown.transmitted_force[keep],
        expected[keep],
        rtol=0,
        atol=1e-12,
        err_msg="F_T must use the shown model's mass",
    )
    assert int(shown.force_map.count.sum()) == int(shown.used.sum())
    np.testing.assert_allclose(
        shown.force_map.total.sum(),
        shown.transmitted_force[shown.used].sum(),
        rtol=1e-9,
        atol=1e-12,
        err_msg="the map must bin the recomputed F_T",
    )


def default_lowpassed(force, states, cutoff):
    spectrum = np.fft.rfft(force)
    freqs = np.fft.rfftfreq(force.size, 1.0 / states.sample_rate)
    return np.fft.irfft(spectrum * (freqs <= cutoff), force.size)


@pytest.fixture(scope="module")
def linear_reference(estimation):
    data, *_ = estimation
    force, displacement = data.segment("estimation")
    return best_linear_approximation(force, displacement, data.sample_rate)


@needs_data
def test_equation_error_fit_meets_the_floors(fitted, linear_reference):
    data, model = fitted
    errors = simulation_errors(model, data, ("arrow", "arrow_no_extrapolation", "multisine_test"))
    # floors: the published peers (studies.silverbox.PUBLISHED_RMS_MV, as tabulated in the
    # README): better than the NARX model on every split and than SUBNET on the arrow
    narx = {k: 1e-3 * v for k, v in PUBLISHED_RMS_MV["NARX"].items()}
    for split in ("arrow", "arrow_no_extrapolation", "multisine_test"):
        assert errors.rms[split] < narx[split], (split, errors.to_dict())
    assert errors.rms["arrow"] < 1e-3 * PUBLISHED_RMS_MV["SUBNET"]["arrow"], errors.to_dict()
    # the mass against scipy's best linear approximation: the mass is the w^2 term of the
    # BLA, which the nonlinear stiffness barely moves; 3 % covers Welch's bias
    np.testing.assert_allclose(
        model.mass.value, linear_reference[1], rtol=0.03, atol=0, err_msg="Silverbox M [kg]"
    )


@needs_data
def test_refinement_lowers_the_arrow_error(fitted):
    data, model = fitted
    force, displacement = data.segment("estimation")
    result = refine_simulation(
        model, force[:20000], displacement[:20000], data.sample_rate, max_evaluations=25
    )
    assert result.improved
    before = simulation_errors(model, data, ("arrow",)).rms["arrow"]
    after = simulation_errors(result.model, data, ("arrow",)).rms["arrow"]
    assert after < before, (before, after)
