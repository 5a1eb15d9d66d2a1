"""Explicit observer gains: overflowing or unstable ones are refused in one line, naming them."""

from __future__ import annotations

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
