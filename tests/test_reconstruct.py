"""Applying an identified model to a second test."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from forcestate import IdentifiedModel, identify, modulated_sine, simulate
from forcestate.cli import main
from forcestate.reconstruct import SERIES_COLUMNS, reconstruct, relative_error

TRUE = {"k1": 1000.0, "b1": 2.0, "k3": 1e7}


def record(frequency, amplitude):
    exc = modulated_sine(frequency, amplitude, 20, 100.0 * frequency)
    return simulate(TRUE, 1.0, exc.force, exc.sample_rate).to_recording()


def test_model_predicts_a_second_test():
    first, second = record(5.0, 10.0), record(3.0, 6.0)
    model = identify(first, mass=1.0, terms="k1,b1,k3").model
    result = reconstruct(model, second)
    assert result.force_relative_error < 1e-3, result.summary()
    assert result.transmitted_force_relative_error < 1e-3, result.summary()
    series = result.series()
    assert tuple(series) == SERIES_COLUMNS
    f, fm = series["force"], series["force_model"]
    valid = result.valid
    np.testing.assert_allclose(
        result.force_relative_error,
        np.linalg.norm(f[valid] - fm[valid]) / np.linalg.norm(f[valid]),
        rtol=1e-12,
        atol=0,
        err_msg="force_relative_error = ||F - (M a + F_T model)|| / ||F||",
    )
    # a linear model misses the cubic spring on the second test
    linear = identify(first, mass=1.0, terms="k1,b1").model
    worse = reconstruct(linear, second)
    assert worse.transmitted_force_relative_error > 10 * result.transmitted_force_relative_error


def test_relative_error_of_zero_signal_is_inf():
    assert relative_error(np.zeros(3), np.ones(3)) == float("inf")


def test_extrapolation_warning():
    small, large = record(5.0, 2.0), record(5.0, 10.0)
    identification = identify(small, mass=1.0, terms="k1,b1,k3")
    ranges = identification.force_map.to_dict()
    result = reconstruct(identification.model, large, identified_ranges=ranges)
    assert any("extrapolates" in w for w in result.warnings)


def test_cli_reconstruct_json_and_series(tmp_path, capsys):
    for name, freq, amp in (("a.csv", 5.0, 10.0), ("b.csv", 3.0, 6.0)):
        code = main(
            [
                "simulate",
                "--mass", "1", "--term", "k1=1000", "--term", "b1=2", "--term", "k3=1e7",
                "--frequency", str(freq), "--amplitude", str(amp), "--cycles", "20",
                "--out", str(tmp_path / name), "--quiet",
            ]
        )  # fmt: skip
        assert code == 0
    model = tmp_path / "model.json"
    argv = ["identify", str(tmp_path / "a.csv"), "--mass", "1", "--terms", "k1,b1,k3"]
    assert main([*argv, "--json", str(model), "--quiet"]) == 0
    IdentifiedModel.from_dict(json.loads(model.read_text()))
    out_json, out_csv = tmp_path / "rec.json", tmp_path / "rec.csv"
    code = main(
        ["reconstruct", str(model), str(tmp_path / "b.csv"), "--json", str(out_json),
         "--out", str(out_csv)]
    )  # fmt: skip
    assert code == 0, capsys.readouterr().err
    data = json.loads(out_json.read_text())
    assert data["force_relative_error"] < 1e-3
    assert [item["role"] for item in data["inputs"]] == ["data", "model"]
    with open(out_csv) as stream:
        header = next(csv.reader(stream))
    assert header[:5] == [
        "time", "force", "force_model", "transmitted_force", "transmitted_force_model"
    ]  # fmt: skip
    assert "displacement_estimated" in header


@pytest.mark.parametrize("text", ["not json", "[1, 2]", '{"mass": {"value": 1}}'])
def test_cli_reconstruct_bad_model(tmp_path, capsys, text):
    model = tmp_path / "model.json"
    model.write_text(text)
    data = tmp_path / "d.csv"
    data.write_text("time,force,acceleration\n")
    out = tmp_path / "o.csv"
    assert main(["reconstruct", str(model), str(data), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("forcestate: error:")
    assert not out.exists()


def test_cli_reconstruct_uses_the_given_observer_gains(tmp_path, capsys):
    """--observer-gains reaches the observer (the errors equal the API's with those gains and
    differ from the designed gains') and the JSON records them; without the observer: refused."""
    first, second = record(5.0, 10.0), record(3.0, 6.0)
    model = identify(first, mass=1.0, terms="k1,b1,k3", estimator="observer").model
    model_path, data_path = tmp_path / "model.json", tmp_path / "b.npz"
    model_path.write_text(json.dumps({**model.to_dict(), "options": {"estimator": "observer"}}))
    np.savez(
        data_path,
        time=np.arange(second.n_samples) / second.sample_rate,
        force=second.force,
        acceleration=second.acceleration,
        displacement=second.displacement,
    )
    gains = [150.0, 9000.0]
    out = tmp_path / "rec.json"
    argv = ["reconstruct", str(model_path), str(data_path), "--quiet"]
    assert main([*argv, "--observer-gains", "150,9000", "--json", str(out)]) == 0
    document = json.loads(out.read_text())
    assert document["estimation"]["gains"]["gains"] == [[150.0], [9000.0]]
    from forcestate.io import read_recording

    read = read_recording(str(data_path))  # the CLI's record, time base included
    given = reconstruct(model, read, estimator_options={"gains": gains, "augmented": False})
    designed = reconstruct(model, read)
    np.testing.assert_allclose(
        document["force_relative_error"],
        given.force_relative_error,
        rtol=1e-9,
        atol=0,
        err_msg="force relative error with the given gains, CLI against API",
    )
    assert given.force_relative_error != designed.force_relative_error
    capsys.readouterr()
    smoother = [*argv, "--estimator", "smoother", "--observer-gains", "150,9000"]
    assert main(smoother) == 2
    assert "--observer-gains needs --estimator observer" in capsys.readouterr().err
