"""Explicit observer gains: overflowing or unstable ones are refused in one line, naming them;
a count that does not fit the record's channels is refused naming the count it needs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from forcestate.cli import main
from forcestate.errors import InputError
from forcestate.estimation.observer import observer_gains

FS = 1000.0  # [Hz]
TERMS = "k1,b1,k3,f_f"


@pytest.mark.parametrize(
    ("gains", "problem"),
    [
        ([1e50, 1e50], "overflow when discretised"),
        ([1e150, 1e150], "overflow when discretised"),
        ([1e308, 1e308], "overflow when discretised"),
        ([1e50, 1e50, 1e50], "overflow when discretised"),
        ([1e308, 1e308, 1e308], "unstable error dynamics"),
        ([np.inf, 1e5], "must be finite"),
        ([300.0, np.nan, 1e6], "must be finite"),
    ],
)
def test_overflowing_gains_are_refused_naming_them(gains, problem):
    with pytest.raises(InputError, match=problem) as caught:
        observer_gains(10.0, FS, gains=gains, augmented=len(gains) == 3)
    message = str(caught.value)
    assert "\n" not in message
    assert f"{gains[0]:.6g}" in message, message


@pytest.mark.parametrize("gains", [[1e20, 1e20], [1e20, 1e20, 1e20], [1e40, 1e40], [400.0, 4e4]])
def test_large_but_representable_gains_still_run(gains):
    design = observer_gains(10.0, FS, gains=gains, augmented=len(gains) == 3)
    for name in ("ad", "bd", "cd", "dd"):
        assert np.all(np.isfinite(getattr(design, name))), name
    radius = np.max(np.abs(np.linalg.eigvals(design.ad)))
    np.testing.assert_array_less(radius, 1.0 + 1e-9, err_msg="discrete error dynamics")


@pytest.fixture(scope="module")
def record(tmp_path_factory, stream_recording):
    rec = stream_recording  # conftest's cubic + Coulomb joint
    path = tmp_path_factory.mktemp("gains") / "rec.npz"
    np.savez(
        path,
        time=np.arange(rec.n_samples) / rec.sample_rate,
        force=rec.force,
        acceleration=rec.acceleration,
        displacement=rec.displacement,
    )
    return str(path)


@pytest.mark.parametrize(
    "route",
    [
        ["identify", "{rec}"],
        ["identify", "{rec}", "--chunk-size", "1000"],
        ["batch", "{rec}", "{rec}"],
    ],
    ids=["in-memory", "chunked", "batch"],
)
@pytest.mark.parametrize("gains", ["1e50,1e50", "1e308,1e308", "1e150,1e150,1e150"])
def test_cli_refuses_overflowing_gains_with_exit_2(record, capsys, route, gains):
    argv = [part.format(rec=record) for part in route]
    argv += ["--mass", "0.9", "--terms", TERMS, "--estimator", "observer"]
    assert main([*argv, "--observer-gains", gains, "--quiet"]) == 2
    error = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert len(error) == 1, error
    assert "observer gains [1e+" in error[0], error[0]


def test_cli_refuses_overflowing_gains_on_dask(record, capsys):
    pytest.importorskip("distributed")
    argv = ["identify", record, "--mass", "0.9", "--terms", TERMS, "--estimator", "observer"]
    assert main([*argv, "--observer-gains", "1e50,1e50", "--dask", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.strip().splitlines() == [
        "forcestate: error: observer gains [1e+50, 1e+50] overflow when discretised at "
        "1000 Hz; give smaller gains"
    ], err


@pytest.fixture(scope="module")
def velocity_record(tmp_path_factory):
    """The cubic + Coulomb joint with a velocity channel too (noise-free, 3001 samples)."""
    from forcestate.excitation import modulated_sine
    from forcestate.simulate import simulate

    ex = modulated_sine(10.0, 100.0, 30, FS)
    sim = simulate({"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10, "f_f": 5.0}, 0.9, ex.force, FS)
    path = tmp_path_factory.mktemp("gains_velocity") / "rec.npz"
    np.savez(
        path,
        time=np.arange(ex.force.size) / FS,
        force=ex.force,
        acceleration=sim.acceleration,
        displacement=sim.displacement,
        velocity=sim.velocity,
    )
    return str(path)


def _identify(record, gains, *extra):
    argv = ["identify", record, "--mass", "0.9", "--terms", TERMS, "--estimator", "observer"]
    return main([*argv, f"--observer-gains={gains}", "--quiet", *extra])


@pytest.mark.parametrize("route", [[], ["--chunk-size", "1000"]], ids=["in-memory", "chunked"])
@pytest.mark.parametrize("gains", ["400,1e5,8e6", "400,1e5"])
def test_displacement_gains_on_a_velocity_record_name_the_count_it_needs(
    velocity_record, capsys, route, gains
):
    assert _identify(velocity_record, gains, *route) == 2
    error = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert len(error) == 1, error
    assert "displacement+velocity channels are 6 values (3 states x 2 channels" in error[0]
    assert "or 4 values (2 states x 2 channels" in error[0], error[0]
    assert f"{len(gains.split(','))} values given" in error[0], error[0]


@pytest.mark.parametrize(
    ("gains", "expected"),
    [
        ("150,0,0,300,0,58000", [[150.0, 0.0], [0.0, 300.0], [0.0, 58000.0]]),
        ("150,0,0,150", [[150.0, 0.0], [0.0, 150.0]]),
        ("163,-66,57,301,10176,55038", [[163.0, -66.0], [57.0, 301.0], [10176.0, 55038.0]]),
    ],
    ids=["six", "four, no bias state", "a negative gain"],
)
def test_six_or_four_gains_run_on_a_velocity_record(velocity_record, tmp_path, gains, expected):
    out = tmp_path / "id.json"
    assert _identify(velocity_record, gains, "--json", str(out)) == 0
    written = json.loads(out.read_text(encoding="utf-8"))["estimation"]["gains"]
    np.testing.assert_allclose(
        written["gains"], expected, rtol=0, atol=0, err_msg="gains read row by row"
    )
    assert written["outputs"] == ["displacement", "velocity"]
    assert written["augmented"] is (len(expected) == 3)


def test_velocity_gains_on_a_displacement_record_name_the_count_it_needs(record, capsys):
    assert _identify(record, "150,0,0,300,0,58000") == 2
    error = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert len(error) == 1, error
    assert "displacement channel are 3 values k1,k2,k3" in error[0], error[0]
    assert "6 values given" in error[0], error[0]


@pytest.mark.parametrize("gains", ["1,2,3,4,5", "1,2,3,4,5,6,7", "1", "400,-1e5,8e6"])
def test_other_counts_and_negative_displacement_gains_are_refused(velocity_record, capsys, gains):
    assert _identify(velocity_record, gains) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"forcestate: error: --observer-gains '{gains}' must be 3 finite gains > 0 (2 without "
        "the bias state) for a displacement channel, or 6 finite gains (4 without it) for "
        "displacement+velocity"
    ], err
