"""reconstruct's errors on identify's sample mask and on all samples (friction sticks).

On a Coulomb friction joint the joint sticks (creeps at the simulator's v_reg ~ 1e-5 m/s)
while the drive is below f_f; there the friction force is whatever holds the joint, not
f_f sign(x'), so an exact model misses it by up to f_f.  identify leaves these samples out
(:func:`forcestate.fit.problem.used_samples`); reconstruct's headline errors must do the
same, and report the all-samples errors next to them.

Measured on the records below (smoother states, 2001 samples each, noise-free): applied
force relative error 8.5e-5 on identify's mask (1464 samples), 3.6e-2 on all 1991 samples
past the transients; the old code reported only the latter.
"""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from forcestate import identify
from forcestate.cli import main
from forcestate.io import read_recording
from forcestate.model import load_model
from forcestate.reconstruct import reconstruct, relative_error

MASS = "1.2"
TERMS = ("--term", "k1=8e4", "--term", "b1=20", "--term", "f_f=3")
MASKED_ATOL = 5e-4  # measured 8.5e-5 (applied), 8.2e-5 (transmitted)
ALL_SAMPLES_MIN = 1e-2  # measured 3.6e-2 (applied), 3.5e-2 (transmitted)


@pytest.fixture(scope="module")
def friction_files(tmp_path_factory):
    """Two noise-free tests of k1 8e4 N/m, b1 20 N s/m, f_f 3 N, M 1.2 kg (forcestate
    simulate, 20 cycles at 100 samples a cycle) and the model identify --json fits on the
    first: (folder, model JSON, second record)."""
    folder = tmp_path_factory.mktemp("friction")
    for name, frequency, amplitude in (("a.npz", "10", "100"), ("b.npz", "7", "60")):
        argv = ["simulate", "--mass", MASS, *TERMS, "--frequency", frequency]
        argv += ["--amplitude", amplitude, "--cycles", "20", "--out", str(folder / name)]
        assert main([*argv, "--quiet"]) == 0
    model = folder / "model.json"
    argv = ["identify", str(folder / "a.npz"), "--mass", MASS, "--terms", "k1,b1,f_f"]
    assert main([*argv, "--json", str(model), "--quiet"]) == 0
    return folder, model, folder / "b.npz"


def test_friction_errors_on_identify_mask_and_on_all_samples(friction_files, capsys):
    """The CLI's headline errors leave the sticks out as identify does: small; the
    all-samples ones (sticks included) are reported next to them and are larger."""
    folder, model, second = friction_files
    out_json, out_csv = folder / "rec.json", folder / "rec.csv"
    argv = ["reconstruct", str(model), str(second), "--json", str(out_json)]
    assert main([*argv, "--out", str(out_csv)]) == 0, capsys.readouterr().err
    printed = capsys.readouterr().out
    document = json.loads(out_json.read_text())
    keys = ("force_relative_error", "transmitted_force_relative_error")
    for key in keys:  # before the fix: 3.6e-2 and 3.5e-2, the sticks included
        np.testing.assert_allclose(
            document[key], 0.0, rtol=0, atol=MASKED_ATOL, err_msg=f"{key} on identify's mask"
        )
    everything = document["all_samples"]
    for key in keys:
        assert everything[key] > ALL_SAMPLES_MIN, (key, everything[key])
        assert everything[key] > 50 * document[key], (key, document[key], everything[key])
    mask = document["sample_mask"]
    assert mask["sign_velocity_fraction"] == 0.05
    assert mask["lowest_speed_used"]["unit"] == "m/s" and mask["lowest_speed_used"]["value"] > 0
    n_used, n_all = document["n_samples_used"], everything["n_samples"]
    assert mask["n_samples_left_out"] == n_all - n_used
    assert 0.1 * n_all < n_all - n_used < 0.5 * n_all, (n_used, n_all)  # the sticks: 26 %
    assert "identify's mask" in printed and "sticks included" in printed, printed
    with open(out_csv) as stream:
        rows = list(csv.DictReader(stream))
    used = np.array([int(row["used"]) for row in rows], dtype=bool)
    valid = np.array([int(row["valid"]) for row in rows], dtype=bool)
    assert used.sum() == n_used and valid.sum() == n_all and not (used & ~valid).any()
    force = np.array([float(row["force"]) for row in rows])
    force_model = np.array([float(row["force_model"]) for row in rows])
    np.testing.assert_allclose(
        relative_error(force[used], force_model[used]),
        document["force_relative_error"],
        rtol=1e-9,
        atol=0,
        err_msg="the JSON's error is the CSV's on its 'used' column",
    )


def test_the_mask_is_identify_own(friction_files):
    """On the same states, reconstruct's mask is the one identify fits on, sample for sample,
    and its errors are the norms over those samples."""
    _, model_path, second = friction_files
    model, _ = load_model(model_path)
    recording = read_recording(second)
    fitted = identify(recording, mass=1.2, terms="k1,b1,f_f", estimator="smoother")
    result = reconstruct(model, recording, states=fitted.states)
    np.testing.assert_array_equal(result.used, fitted.used, err_msg="identify's used samples")
    assert result.used.sum() < result.valid.sum()
    used = result.used
    np.testing.assert_allclose(
        result.transmitted_force_relative_error,
        np.linalg.norm(result.transmitted_force[used] - result.transmitted_force_model[used])
        / np.linalg.norm(result.transmitted_force[used]),
        rtol=1e-12,
        atol=0,
        err_msg="transmitted force error over identify's mask",
    )
    valid = result.valid
    np.testing.assert_allclose(
        result.force_relative_error_all_samples,
        relative_error(recording.force[valid], result.force_model[valid]),
        rtol=1e-12,
        atol=0,
        err_msg="applied force error over every valid sample",
    )


def test_the_model_json_fraction_sets_the_mask(friction_files, capsys):
    """options.sign_velocity_fraction of the model's JSON is the mask's fraction (as the API's
    argument); a malformed one is refused naming the file and the field."""
    folder, model, second = friction_files
    saved = json.loads(model.read_text())
    wider = folder / "wider.json"
    wider.write_text(
        json.dumps({**saved, "options": {**saved["options"], "sign_velocity_fraction": 0.2}})
    )
    out = folder / "wider_rec.json"
    assert main(["reconstruct", str(wider), str(second), "--json", str(out), "--quiet"]) == 0
    document = json.loads(out.read_text())
    assert document["sample_mask"]["sign_velocity_fraction"] == 0.2
    loaded, _ = load_model(wider)
    api = reconstruct(
        loaded, read_recording(second), estimator="smoother", sign_velocity_fraction=0.2
    )
    default = reconstruct(loaded, read_recording(second), estimator="smoother")
    assert document["n_samples_used"] == int(api.used.sum()) < int(default.used.sum())
    np.testing.assert_allclose(
        document["force_relative_error"],
        api.force_relative_error,
        rtol=1e-12,
        atol=0,
        err_msg="CLI against API at the model's fraction",
    )
    for bad in (1.5, -0.1, "0.05", True, [0.05]):
        broken = folder / "broken.json"
        broken.write_text(
            json.dumps({**saved, "options": {**saved["options"], "sign_velocity_fraction": bad}})
        )
        capsys.readouterr()
        assert main(["reconstruct", str(broken), str(second), "--quiet"]) == 2, bad
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and str(broken) in err, err
        assert "options.sign_velocity_fraction" in err, err


def test_without_a_sign_term_both_masks_are_the_valid_samples(friction_files):
    """No friction term: identify's mask is every sample past the transients, the two sets
    of errors are the same numbers and the summary keeps its one-figure lines."""
    _, _, second = friction_files
    recording = read_recording(second)
    model = identify(recording, mass=1.2, terms="k1,b1", estimator="smoother").model
    result = reconstruct(model, recording, estimator="smoother")
    assert result.sign_velocity_fraction is None and result.lowest_speed_used() is None
    np.testing.assert_array_equal(result.used, result.valid, err_msg="no sign term")
    assert result.force_relative_error == result.force_relative_error_all_samples
    assert (
        result.transmitted_force_relative_error
        == result.transmitted_force_relative_error_all_samples
    )
    assert "identify's mask" not in result.summary()
    document = result.to_dict()
    assert document["sample_mask"]["sign_velocity_fraction"] is None
    assert document["sample_mask"]["n_samples_left_out"] == 0
