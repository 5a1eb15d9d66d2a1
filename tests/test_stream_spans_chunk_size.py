"""The observer on a record read whole honours the chunk size (B10): its spans are the
plan's chunks when these cut the record finer than one span per worker, and the result
does not depend on the cut (to 1e-9 relative), the threaded spans equal to the chunks."""

from __future__ import annotations

import json

import numpy as np
import pytest

from forcestate.cli import main
from forcestate.stream import ArraySource, identify_stream
from forcestate.stream.spans import MIN_SPAN, span_bounds

TERMS = "k1,b1,k3,f_f"


@pytest.fixture(scope="module")
def long_record():
    """60001 samples at 2 kHz of the cubic + Coulomb joint under a swept random force,
    1 % noise."""
    from forcestate.simulate import measure, simulate

    fs, n = 2000.0, 60001
    rng = np.random.default_rng(11)
    t = np.arange(n) / fs
    force = 60.0 * np.sin(2 * np.pi * (3.0 + 4.0 * t / t[-1]) * t) + rng.normal(0, 5.0, n)
    sim = simulate({"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10, "f_f": 5.0}, 0.9, force, fs)
    noise = {"force": 0.01, "acceleration": 0.01, "displacement": 0.01}
    return measure(sim, noise=noise, rng=np.random.default_rng(12))


def test_span_bounds_follow_the_chunks_when_finer():
    chunks = ((0, 4096), (4096, 8192), (8192, 10000))
    assert span_bounds(10000, 1, chunks) == chunks
    assert span_bounds(10000, 2, chunks) == chunks
    halves = ((0, 12000), (12000, 20000))
    assert span_bounds(20000, 4, halves) == (
        (0, 5000),
        (5000, 10000),
        (10000, 15000),
        (15000, 20000),
    )
    assert span_bounds(10000, 1, ((0, 10000),)) == ((0, 10000),)
    assert len(span_bounds(8 * MIN_SPAN, 4, ((0, 8 * MIN_SPAN),))) == 4


def _values(result) -> dict:
    model = result.model
    out = {name: model.parameters[name].value for name in model.parameters}
    out.update({f"se {name}": model.parameters[name].stderr for name in model.parameters})
    out["rms"] = result.fit.rms_residual
    out["motion"] = result.analysis.test_frequency
    out["inertia"] = result.analysis.inertial_force_ratio
    return out


@pytest.mark.parametrize("workers", [1, 2])
def test_threaded_spans_honour_the_chunk_size(long_record, workers):
    source = ArraySource.of_recording(long_record)
    common = {"mass": 0.9, "terms": TERMS, "estimator": "observer"}
    spans = identify_stream(source, **common, chunk_size=4096, workers=workers)
    assert spans.options["engine"] == "threads"
    assert (spans.options["n_chunks"], spans.options["chunk_size"]) == (15, 4096)
    chunked = identify_stream(source, **common, chunk_size=4096, cache_bytes=0)
    whole = identify_stream(source, **common, chunk_size=1 << 18, workers=1)
    assert (whole.options["n_chunks"], whole.options["chunk_size"]) == (1, 60001)
    reference = _values(whole)
    for result in (spans, chunked):
        got = _values(result)
        for key, value in reference.items():
            np.testing.assert_allclose(got[key], value, rtol=1e-9, err_msg=key)
        assert result.warnings == whole.warnings


def test_cli_chunk_size_on_a_record_read_whole(long_record, tmp_path):
    rec = long_record
    path = tmp_path / "long.npz"
    np.savez(
        path,
        time=np.arange(rec.n_samples) / rec.sample_rate,
        force=rec.force,
        acceleration=rec.acceleration,
        displacement=rec.displacement,
    )
    out = tmp_path / "c.json"
    argv = ["identify", str(path), "--mass", "0.9", "--terms", TERMS, "--estimator", "observer"]
    assert main([*argv, "--chunk-size", "4096", "--json", str(out), "--quiet"]) == 0
    options = json.loads(out.read_text())["options"]
    assert (options["chunk_size"], options["n_chunks"]) == (4096, 15), options
