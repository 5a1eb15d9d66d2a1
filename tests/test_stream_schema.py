"""One result class and one JSON schema whichever engine ran (issue 13, one engine).

The in-memory pipeline and the streamed engines (chunks, threads) return the same frozen
:class:`forcestate.identification.Identification`; their documents have the same keys at
every level, and what an engine cannot fill is ``null``, never missing; no key is filled
on one side and ``null`` on the other.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from forcestate.identification import ENGINES, Identification, RecordSummary, StateSummary
from forcestate.model import load_model
from forcestate.pipeline import identify
from forcestate.stream import ArraySource, identify_stream

TERMS = "k1,b1,k3,f_f"

# every engine fills the same keys: how the record was cut (in memory: one piece of the
# record's length), the observer's design frequency and gains (in memory its States carry
# the design); the contents are compared leaf by leaf in tests/test_stream_content.py


def one_sided_nulls(memory, streamed, path="") -> dict[str, str]:
    """Paths where one document has ``null`` and the other a value ({path: side with null}),
    after asserting that both have the same keys at every level (lists of objects
    element by element)."""
    if isinstance(memory, dict) and isinstance(streamed, dict):
        assert memory.keys() == streamed.keys(), (path, sorted(set(memory) ^ set(streamed)))
        out = {}
        for key in memory:
            out.update(one_sided_nulls(memory[key], streamed[key], f"{path}.{key}"))
        return out
    if (memory is None) != (streamed is None):
        return {path: "memory" if memory is None else "streamed"}
    if memory is None:
        return {}
    assert isinstance(memory, dict) == isinstance(streamed, dict), path
    assert isinstance(memory, list) == isinstance(streamed, list), path
    if isinstance(memory, list) and any(isinstance(item, dict) for item in memory + streamed):
        assert len(memory) == len(streamed), path
        out = {}
        for k, (a, b) in enumerate(zip(memory, streamed, strict=True)):
            out.update(one_sided_nulls(a, b, f"{path}[{k}]"))
        return out
    return {}


@pytest.mark.parametrize("fit_on", ["samples", "map"])
@pytest.mark.parametrize(
    ("estimator", "chunk_size", "cache_bytes", "engine"),
    [("observer", 1000, 0, "chunked"), ("observer", 700, 1 << 30, "threads"),
     ("smoother", 1000, 0, "chunked")],
)  # fmt: skip
def test_streamed_and_in_memory_documents_have_one_schema(
    stream_recording, fit_on, estimator, chunk_size, cache_bytes, engine
):
    memory = identify(stream_recording, mass=0.9, terms=TERMS, estimator=estimator, fit_on=fit_on)
    streamed = identify_stream(
        ArraySource.of_recording(stream_recording),
        mass=0.9,
        terms=TERMS,
        estimator=estimator,
        fit_on=fit_on,
        chunk_size=chunk_size,
        cache_bytes=cache_bytes,
    )
    assert type(streamed) is type(memory) is Identification
    assert isinstance(streamed.states, StateSummary)
    assert isinstance(streamed.recording, RecordSummary)
    a, b = memory.to_dict(), streamed.to_dict()
    assert one_sided_nulls(a, b) == {}
    assert (a["options"]["engine"], b["options"]["engine"]) == ("memory", engine)
    assert set(ENGINES) >= {a["options"]["engine"], b["options"]["engine"]}
    assert a["recording"] == b["recording"]  # the same record described the same way
    assert a["estimation"]["channels"] == b["estimation"]["channels"]
    assert a["estimation"]["settle_samples"] == b["estimation"]["settle_samples"]
    json.dumps(b)  # plain JSON types only


def test_cli_streamed_json_reads_as_the_in_memory_json(stream_recording, tmp_path, capsys):
    """``identify FILE --json`` and ``identify FILE --chunk-size N --json`` (the CLI's
    defaults: smoother, gain restoration) write one schema; the model JSON of
    the streamed run loads as the in-memory one does (``simulate/reconstruct --model``)."""
    from forcestate.cli import main

    path = tmp_path / "rec.npz"
    channels = {r.value: c.data for r, c in stream_recording.channels.items()}
    np.savez(path, time=stream_recording.time, **channels)
    common = ["identify", str(path), "--mass", "0.9", "--terms", TERMS]
    assert main([*common, "--json", str(tmp_path / "memory.json")]) == 0
    memory_text = capsys.readouterr().out
    args = [*common, "--chunk-size", "1000", "--json", str(tmp_path / "streamed.json")]
    assert main(args) == 0
    streamed_text = capsys.readouterr().out
    a = json.loads((tmp_path / "memory.json").read_text())
    b = json.loads((tmp_path / "streamed.json").read_text())
    assert one_sided_nulls(a, b) == {}  # the stream restores the smoother's gain too
    assert a["inputs"] == b["inputs"]  # the same file, the same digest
    model, _ = load_model(tmp_path / "streamed.json")
    for name, value in model.values().items():
        assert value == b["parameters"].get(name, b["mass"])["value"], name
    # one summary function: the same lines, the streamed run's with its engine line
    assert "engine: chunked, 3001 samples in 4 chunks of at most 1000 samples" in streamed_text
    assert "engine:" not in memory_text
    first = [line.split()[0] for line in memory_text.splitlines() if line.strip()][:6]
    assert [line.split()[0] for line in streamed_text.splitlines() if line.strip()][:6] == first


@pytest.mark.parametrize(
    ("extra", "leaf"),
    [
        (["--estimator", "observer", "--observer-gains", "100,1000"], ("estimation", "mean_bias")),
        (["--terms", "k1,b1,k3,f_f,f_f_pos,f_f_neg"], ("fit", "condition_number")),
    ],
)
def test_cli_engines_agree_on_the_leaves_an_audit_found_one_sided(
    stream_recording, tmp_path, extra, leaf
):
    """A 2-gain observer has no bias state: its mean bias is null streamed too (was
    {"value": 0.0}); a rank-deficient design's condition number is infinite (JSON null) in
    memory too (was lstsq's 9.4e15 against the stream's inf), with the same warnings."""
    from forcestate.cli import main

    path = tmp_path / "rec.npz"
    channels = {r.value: c.data for r, c in stream_recording.channels.items()}
    np.savez(path, time=stream_recording.time, **channels)
    if "--terms" not in extra:
        extra = ["--terms", TERMS, *extra]
    common = ["identify", str(path), "--mass", "0.9", *extra, "--quiet"]
    assert main([*common, "--json", str(tmp_path / "memory.json")]) == 0
    assert main([*common, "--chunk-size", "1000", "--json", str(tmp_path / "streamed.json")]) == 0
    a = json.loads((tmp_path / "memory.json").read_text())
    b = json.loads((tmp_path / "streamed.json").read_text())
    assert one_sided_nulls(a, b) == {}
    assert a[leaf[0]][leaf[1]] is None and b[leaf[0]][leaf[1]] is None, leaf
    assert a["warnings"] == b["warnings"]


def test_streamed_summary_names_its_pieces(stream_recording):
    """The engine line counts the pieces actually run: chunks of the chunk size, or spans
    of an in-memory record, which honour the chunk size too (3001 samples at chunk size
    1000 is 4 chunks or 4 spans; at chunk size 4096 one span of the record)."""
    source = ArraySource.of_recording(stream_recording)
    common = {"mass": 0.9, "terms": TERMS, "chunk_size": 1000}
    chunked = identify_stream(source, **common, cache_bytes=0)
    spans = identify_stream(source, **common, workers=1)
    whole = identify_stream(source, **{**common, "chunk_size": 4096}, workers=1)
    assert (chunked.options["n_chunks"], chunked.options["chunk_size"]) == (4, 1000)
    assert (spans.options["n_chunks"], spans.options["chunk_size"]) == (4, 1000)
    assert (whole.options["n_chunks"], whole.options["chunk_size"]) == (1, 3001)
    assert "3001 samples in 4 spans of at most 1000 samples" in spans.summary()
    assert "3001 samples in 1 span of at most 3001 samples" in whole.summary()


def test_dask_document_has_the_same_schema(stream_recording):
    """The Dask engine (its threads in this process) writes the same document too."""
    pytest.importorskip("dask")
    from forcestate.stream.distributed import identify_dask

    memory = identify(stream_recording, mass=0.9, terms=TERMS, estimator="observer")
    streamed = identify_dask(
        ArraySource.of_recording(stream_recording), mass=0.9, terms=TERMS, chunk_size=800
    )
    assert one_sided_nulls(memory.to_dict(), streamed.to_dict()) == {}
    assert streamed.options["engine"] == "dask"
    assert "engine: dask, 3001 samples in 4 chunks of at most 800 samples" in streamed.summary()
