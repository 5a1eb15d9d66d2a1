"""A NaN or inf anywhere in a streamed record: refused when it is opened in the words of
the record read whole (how many, of how many samples, at which record sample), whatever
the estimator or engine; in a source built from arrays (not checked when built) the
chunk pass that meets it refuses in one line naming the channel and the first such
sample."""

from __future__ import annotations

import numpy as np
import pytest

from forcestate.cli import main
from forcestate.errors import InputError
from forcestate.excitation import modulated_sine
from forcestate.simulate import measure, simulate

h5py = pytest.importorskip("h5py")

FS = 1000.0  # [Hz]
TERMS = "k1,b1,k3,f_f"
CASES = [
    ("force", 4900, np.nan, "1 NaN, 0 inf"),
    ("acceleration", 30, np.inf, "0 NaN, 1 inf"),
    ("displacement", 4321, np.nan, "1 NaN, 0 inf"),
]


@pytest.fixture(scope="module")
def recording():
    ex = modulated_sine(10.0, 100.0, 50, FS)
    sim = simulate({"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10, "f_f": 5.0}, 0.9, ex.force, FS)
    noise = {"force": 0.01, "acceleration": 0.01, "displacement": 0.01}
    return measure(sim, noise=noise, rng=np.random.default_rng(3))


def _arrays(recording, role, position, value) -> dict:
    arrays = {name: np.array(getattr(recording, name)) for name in ("force", "acceleration")}
    arrays["displacement"] = np.array(recording.displacement)
    arrays[role][position] = value
    return arrays


def _write(path, recording, role, position, value):
    with h5py.File(path, "w") as handle:
        handle.attrs["sample_rate"] = FS
        for name, values in _arrays(recording, role, position, value).items():
            handle.create_dataset(name, data=values)
    return str(path)


def _error_lines(capsys) -> list:
    return [line for line in capsys.readouterr().err.splitlines() if "error" in line]


@pytest.mark.parametrize("engine", [[], ["--estimator", "observer"], ["--dask"]])
@pytest.mark.parametrize(("role", "position", "value", "counts"), CASES)
def test_a_non_finite_sample_is_named_as_read_whole(
    recording, tmp_path, capsys, engine, role, position, value, counts
):
    if engine == ["--dask"]:
        pytest.importorskip("distributed")
        engine = ["--dask", "--estimator", "observer"]
    path = _write(tmp_path / "rec.h5", recording, role, position, value)
    argv = ["identify", path, "--mass", "0.9", "--terms", TERMS, "--quiet"]
    assert main(argv) == 2
    whole = _error_lines(capsys)
    assert main([*argv, "--chunk-size", "1000", *engine]) == 2
    err = _error_lines(capsys)
    assert len(err) == 1 and err == whole, (err, whole)
    expected = (
        f"forcestate: error: {path}: channel '{role}': 1 non-finite value(s) ({counts}) "
        f"of {recording.n_samples}, at sample(s) {position} (counting from 0)"
    )
    assert err[0] == expected, err[0]


@pytest.mark.parametrize("estimator", ["smoother", "observer", "dask"])
@pytest.mark.parametrize(("role", "position", "value", "counts"), CASES)
def test_the_chunk_pass_names_a_non_finite_sample_of_arrays(
    recording, estimator, role, position, value, counts
):
    from forcestate.stream import ArraySource, identify_stream

    source = ArraySource(FS, **_arrays(recording, role, position, value))
    options = {"mass": 0.9, "terms": TERMS, "chunk_size": 1000}
    if estimator == "dask":
        pytest.importorskip("dask")
        from forcestate.stream.distributed import identify_dask

        run = lambda: identify_dask(source, estimator="observer", **options)  # noqa: E731
    else:
        run = lambda: identify_stream(source, estimator=estimator, **options)  # noqa: E731
    with pytest.raises(InputError) as refusal:
        run()
    message = str(refusal.value)
    assert f"channel '{role}': 1 non-finite value(s) ({counts})" in message, message
    assert f"the first at sample {position} (counting from 0)" in message, message
    low, high = (int(v) for v in message.split(" in samples ")[1].split(",")[0].split("-"))
    assert low <= position <= high, message  # the samples read when it was met
