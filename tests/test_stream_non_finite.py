"""A NaN or inf past the streamed record's checked middle: the chunk pass that meets it
refuses in one line naming the file, the channel and the first such sample, whatever the
estimator or engine (the in-memory reader names them the same way)."""

from __future__ import annotations

import numpy as np
import pytest

from forcestate.cli import main
from forcestate.excitation import modulated_sine
from forcestate.simulate import measure, simulate

h5py = pytest.importorskip("h5py")

FS = 1000.0  # [Hz]
TERMS = "k1,b1,k3,f_f"


@pytest.fixture(scope="module")
def recording():
    ex = modulated_sine(10.0, 100.0, 50, FS)
    sim = simulate({"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10, "f_f": 5.0}, 0.9, ex.force, FS)
    noise = {"force": 0.01, "acceleration": 0.01, "displacement": 0.01}
    return measure(sim, noise=noise, rng=np.random.default_rng(3))


def _write(path, recording, role, position, value):
    with h5py.File(path, "w") as handle:
        handle.attrs["sample_rate"] = FS
        for name in ("force", "acceleration", "displacement"):
            values = np.array(getattr(recording, name))
            if name == role:
                values[position] = value
            handle.create_dataset(name, data=values)
    return str(path)


@pytest.mark.parametrize("engine", [[], ["--estimator", "observer"], ["--dask"]])
@pytest.mark.parametrize(
    ("role", "position", "value", "counts"),
    [
        ("force", 4900, np.nan, "1 NaN, 0 inf"),
        ("acceleration", 30, np.inf, "0 NaN, 1 inf"),
        ("displacement", 4321, np.nan, "1 NaN, 0 inf"),
    ],
)
def test_a_late_non_finite_sample_is_named(
    recording, tmp_path, capsys, monkeypatch, engine, role, position, value, counts
):
    import forcestate.stream.source as source_module

    if engine == ["--dask"]:
        pytest.importorskip("distributed")
        engine = ["--dask", "--estimator", "observer"]
    monkeypatch.setattr(source_module, "CHECKED_SAMPLES", 256)  # the sample is not checked
    path = _write(tmp_path / "rec.h5", recording, role, position, value)
    argv = ["identify", path, "--mass", "0.9", "--terms", TERMS, "--chunk-size", "1000"]
    assert main([*argv, *engine, "--quiet"]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert len(err) == 1, err
    assert f"channel '{role}': 1 non-finite value(s) ({counts})" in err[0], err[0]
    assert f"the first at sample {position} (counting from 0)" in err[0], err[0]
    low, high = (int(v) for v in err[0].split(" in samples ")[1].split(",")[0].split("-"))
    assert low <= position <= high, err[0]  # the samples read when it was met
    assert err[0].startswith(f"forcestate: error: {path}: "), err[0]
