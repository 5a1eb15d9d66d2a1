"""Streamed term selection through the CLI (``identify --terms auto --chunk-size N``).

The streamed run (:mod:`forcestate.stream.autoselect`) must write the in-memory run's
document: the same chosen terms, every numeric leaf within rtol 1e-9, every other leaf
equal, but the engine's name and how the record was cut.  Two selection scores are
differences of nearly equal numbers and are compared on the scale of what they are the
difference of: ``delta_bic`` (a difference of two BICs, ~1e3 here: within 1e-9 of the
selection's BIC) and ``cv_gain`` (1 - a ratio of two cross-validated errors, each an RSS
with the cancellation of a fit with R^2 ~ 0.9999: atol 1e-11; measured up to 4e-12).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from test_stream_content import CUT, ENGINE, RTOL, leaves

SHAPE = ["--shape", "x_db=1e-4", "--shape", "v_s=0.01"]
CV_ATOL = 1e-11  # cv_gain: 1 - ratio of two cross-validated errors (module docstring)


@pytest.fixture(scope="module")
def record_path(stream_recording, tmp_path_factory):
    path = tmp_path_factory.mktemp("auto") / "rec.npz"
    channels = {r.value: c.data for r, c in stream_recording.channels.items()}
    np.savez(path, time=stream_recording.time, **channels)
    return path


def _run(args, out) -> dict:
    from forcestate.cli import main

    assert main([*args, "--quiet", "--json", str(out)]) == 0, args
    return json.loads(out.read_text())


def _assert_same_document(memory: dict, streamed: dict, err: str) -> None:
    la, lb = leaves(memory), leaves(streamed)
    assert set(la) == set(lb), (err, sorted(set(la) ^ set(lb)))
    expected = set(ENGINE) | (CUT if streamed["options"]["n_chunks"] != 1 else set())
    bic_scale = abs(memory["selection"]["bic"])
    differing = set()
    for path, x in la.items():
        y = lb[path]
        if isinstance(x, (int, float)) and not isinstance(x, bool) and path not in expected:
            if path.endswith(".delta_bic"):
                np.testing.assert_allclose(
                    y, x, rtol=0, atol=RTOL * bic_scale, err_msg=f"{err}: {path} (BIC units)"
                )
            elif path.endswith(".cv_gain"):
                np.testing.assert_allclose(
                    y, x, rtol=0, atol=CV_ATOL, err_msg=f"{err}: {path} (dimensionless)"
                )
            elif not (math.isnan(x) and math.isnan(y)) and not math.isclose(
                x, y, rel_tol=RTOL, abs_tol=0.0
            ):
                differing.add(path)
        elif x != y or type(x) is not type(y):
            differing.add(path)
    assert differing == expected, (err, sorted(differing ^ expected))


@pytest.mark.parametrize("estimator", ["observer", "smoother"])
@pytest.mark.parametrize("mass", [["--mass", "0.9"], ["--fit-mass"]], ids=["given", "fitted"])
def test_streamed_auto_writes_the_in_memory_document(record_path, tmp_path, estimator, mass):
    common = ["identify", str(record_path), *mass, "--terms", "auto", *SHAPE]
    common += ["--estimator", estimator]
    memory = _run(common, tmp_path / "memory.json")
    assert memory["options"]["terms"] == "auto" and memory["selection"]["chosen"]
    for chunk_size in (17, 1000, 1 << 20):
        streamed = _run([*common, "--chunk-size", str(chunk_size)], tmp_path / "s.json")
        assert streamed["options"]["engine"] != "memory"
        assert streamed["selection"]["chosen"] == memory["selection"]["chosen"]
        assert streamed["terms"] == memory["terms"] == memory["selection"]["chosen"]
        _assert_same_document(memory, streamed, f"{estimator}/{mass[0]}/chunks of {chunk_size}")


def test_document_comparison_sees_a_moved_score(record_path, tmp_path):
    """The comparison is not blind: a delta_bic moved past its tolerance fails."""
    common = ["identify", str(record_path), "--mass", "0.9", "--terms", "auto", *SHAPE]
    memory = _run([*common, "--estimator", "observer"], tmp_path / "m.json")
    moved = json.loads(json.dumps(memory))
    score = moved["selection"]["scores"]["k1"]
    score["delta_bic"] += 10 * RTOL * abs(memory["selection"]["bic"])
    with pytest.raises(AssertionError, match="delta_bic"):
        _assert_same_document(memory, moved, "moved")


@pytest.mark.parametrize(
    ("extra", "phrase"),
    [
        (["--shape", "x_db=1e-4"], "--shape v_s=VALUE"),
        ([], "x_db, v_s"),
        ([*SHAPE, "--fit-on", "map"], "--fit-on map"),
        ([*SHAPE, "--dask"], "Dask"),
    ],
)
def test_streamed_auto_refuses_what_it_lacks_in_one_line(
    record_path, tmp_path, capsys, extra, phrase
):
    from forcestate.cli import main

    out = tmp_path / "out.json"
    args = ["identify", str(record_path), "--mass", "0.9", "--terms", "auto", *extra]
    assert main([*args, "--chunk-size", "700", "--json", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and phrase in err[0] and "--terms auto" in err[0], err
    assert not out.exists()


def test_api_refusals(stream_recording):
    from forcestate.errors import InputError
    from forcestate.stream import ArraySource, identify_stream
    from forcestate.stream.distributed import identify_dask

    source = ArraySource.of_recording(stream_recording)
    with pytest.raises(InputError, match="x_db, v_s"):
        identify_stream(source, mass=0.9, terms="auto", estimator="observer")
    with pytest.raises(InputError, match="fits on samples"):
        identify_stream(
            source, mass=0.9, terms="auto", shape={"x_db": 1e-4, "v_s": 0.01}, fit_on="map"
        )
    with pytest.raises(InputError, match="does not run on Dask"):
        identify_dask(source, mass=0.9, terms="auto")
    with pytest.raises(InputError, match="candidates of terms='auto'"):
        identify_stream(source, mass=0.9, terms="k1,b1", library=("k1", "b1"))


def test_api_library_streamed_equals_in_memory(stream_recording):
    """``identify_stream(terms="auto", library=...)`` as ``forcestate.identify``."""
    from forcestate.pipeline import identify
    from forcestate.stream import ArraySource, identify_stream

    common = {"mass": 0.9, "terms": "auto", "estimator": "observer", "shape": {"x_db": 1e-4}}
    library = ("k1", "k2", "k3", "b1", "k_db", "f_f")
    memory = identify(stream_recording, library=library, **common).to_dict()
    streamed = identify_stream(
        ArraySource.of_recording(stream_recording), library=library, chunk_size=500, **common
    ).to_dict()
    assert streamed["selection"]["library"] == list(library)
    _assert_same_document(memory, streamed, "library, chunks of 500")
