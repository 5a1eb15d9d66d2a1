"""The negative-coefficient warnings of a passive joint come with every result of the API
(in memory, streamed, on Dask, joint, batch: :func:`forcestate.model.passivity_warnings`
where the result is built), once each, and the CLI prints them once."""

from __future__ import annotations

import json

import numpy as np
import pytest

from forcestate.cli import main
from forcestate.model import PASSIVE_TERMS
from forcestate.pipeline import identify
from forcestate.recording import Recording
from forcestate.stream import ArraySource, identify_stream

PASSIVE_TEXT = "implausible for a passive joint"
TERMS = "k1,b1,k3,f_f"
MASS = 0.9  # [kg], conftest's stream_recording
CHUNK = 500  # samples a chunk: the 3001-sample record in 7 chunks


@pytest.fixture(scope="module")
def flipped(stream_recording):
    """conftest's joint with the force channel's sign flipped (a forgotten ``sign = -1``)."""
    rec = stream_recording
    return Recording.from_arrays(
        sample_rate=rec.sample_rate,
        force=-rec.force,
        acceleration=rec.acceleration,
        displacement=rec.displacement,
        source="flipped",
    )


def _negative(parameters: dict) -> list:
    """The passive terms below zero, in PASSIVE_TERMS order; ``parameters`` maps a name to
    its value [SI]."""
    return [name for name in PASSIVE_TERMS if parameters.get(name, 0.0) < 0]


def _values(model) -> dict:
    return {name: parameter.value for name, parameter in model.parameters.items()}


def _assert_warned_once(warnings, values: dict, where: str) -> None:
    """One warning for each negative passive coefficient of ``values``, naming its value."""
    passive = [message for message in warnings if PASSIVE_TEXT in message]
    negative = _negative(values)
    assert negative, f"{where}: the flipped force should give a negative coefficient: {values}"
    assert [message.split(" = ")[0] for message in passive] == negative, f"{where}: {passive}"
    for name, message in zip(negative, passive, strict=True):
        assert message.startswith(f"{name} = {values[name]:.4g} "), f"{where}: {message}"


def test_in_memory_identify_warns_once_of_each_negative_coefficient(flipped, stream_recording):
    result = identify(flipped, mass=MASS, terms=TERMS)
    _assert_warned_once(result.warnings, _values(result.model), "identify")
    assert result.to_dict()["warnings"] == list(result.warnings)
    plain = identify(stream_recording, mass=MASS, terms=TERMS)
    assert not any(PASSIVE_TEXT in message for message in plain.warnings), plain.warnings


def test_displacement_objective_warns_of_its_own_model_once(flipped):
    result = identify(flipped, mass=MASS, terms="k1,b1,k3", objective="displacement")
    _assert_warned_once(result.warnings, _values(result.model), "displacement objective")
    passive = [message for message in result.warnings if PASSIVE_TEXT in message]
    assert list(result.warnings[-len(passive) :]) == passive, "the refit's warnings come last"


@pytest.mark.parametrize("estimator", ["smoother", "observer"])
def test_streamed_identify_warns_once_of_each_negative_coefficient(flipped, estimator):
    source = ArraySource.of_recording(flipped, flipped.source)
    result = identify_stream(  # no state cache: the observer walks the chunks too
        source, mass=MASS, terms=TERMS, chunk_size=CHUNK, estimator=estimator, cache_bytes=0
    )
    assert result.options["n_chunks"] > 1, result.options
    _assert_warned_once(result.warnings, _values(result.model), f"streamed {estimator}")


def test_streamed_selection_keeps_the_warnings_once_and_last(flipped):
    source = ArraySource.of_recording(flipped, flipped.source)
    result = identify_stream(
        source, mass=MASS, terms="auto", library=TERMS.split(","), chunk_size=CHUNK
    )
    assert result.selection is not None
    _assert_warned_once(result.warnings, _values(result.model), "streamed terms='auto'")
    passive = [message for message in result.warnings if PASSIVE_TEXT in message]
    assert list(result.warnings[-len(passive) :]) == passive, result.warnings


def test_identify_dask_warns_once_of_each_negative_coefficient(flipped):
    pytest.importorskip("dask")
    from forcestate.stream.distributed import identify_dask

    source = ArraySource.of_recording(flipped, flipped.source)
    result = identify_dask(source, mass=MASS, terms=TERMS, chunk_size=CHUNK, estimator="observer")
    assert result.options["engine"] == "dask"
    _assert_warned_once(result.warnings, _values(result.model), "identify_dask")


def test_joint_fit_warns_once_of_the_joint_model(flipped, stream_recording):
    from forcestate.multirecord import identify_joint

    result = identify_joint([flipped, stream_recording], mass=MASS, terms="k1,b1")
    _assert_warned_once(result.warnings, _values(result.model), "joint fit")
    for record in result.records:  # a record's own fit's signs are not the joint model's
        assert not any(PASSIVE_TEXT in message for message in record.warnings), record.warnings


def test_batch_warns_once_for_each_record_and_for_the_pooled_fit(flipped, stream_recording):
    pytest.importorskip("dask")
    from forcestate.stream.distributed import identify_batch

    sources = [ArraySource.of_recording(r, r.source) for r in (flipped, stream_recording)]
    batch = identify_batch(sources, mass=MASS, terms=TERMS, chunk_size=CHUNK)
    first, second = batch.records
    _assert_warned_once(first.warnings, _values(first.model), "batch record 1")
    assert not any(PASSIVE_TEXT in message for message in second.warnings), second.warnings
    _assert_warned_once(batch.warnings, batch.coefficients, "batch pooled")
    assert batch.to_dict()["pooled"]["warnings"] == list(batch.warnings)


def _save(path, recording) -> str:
    np.savez(
        path,
        time=np.arange(recording.n_samples) / recording.sample_rate,
        force=recording.force,
        acceleration=recording.acceleration,
        displacement=recording.displacement,
    )
    return str(path)


@pytest.mark.parametrize("engine", [[], ["--chunk-size", str(CHUNK)]], ids=["memory", "stream"])
def test_cli_identify_prints_each_warning_once(flipped, tmp_path, capsys, engine):
    path = _save(tmp_path / "flipped.npz", flipped)
    out = tmp_path / "result.json"
    argv = ["identify", path, "--mass", str(MASS), "--terms", TERMS, *engine]
    assert main([*argv, "--json", str(out)]) == 0
    captured = capsys.readouterr()
    document = json.loads(out.read_text())
    values = {name: p["value"] for name, p in document["parameters"].items()}
    _assert_warned_once(document["warnings"], values, "identify --json")
    printed = [line for line in captured.out.splitlines() if PASSIVE_TEXT in line]
    expected = [f"warning: {m}" for m in document["warnings"] if PASSIVE_TEXT in m]
    assert printed == expected, captured.out
    assert PASSIVE_TEXT not in captured.err, captured.err


def test_cli_batch_prints_each_warning_once(flipped, stream_recording, tmp_path, capsys):
    pytest.importorskip("dask")
    paths = [
        _save(tmp_path / "flipped.npz", flipped),
        _save(tmp_path / "rec.npz", stream_recording),
    ]
    out = tmp_path / "batch.json"
    argv = ["batch", *paths, "--mass", str(MASS), "--terms", TERMS, "--chunk-size", str(CHUNK)]
    assert main([*argv, "--json", str(out)]) == 0
    captured = capsys.readouterr()
    document = json.loads(out.read_text())
    pooled = document["pooled"]
    values = {name: p["value"] for name, p in pooled["parameters"].items()}
    _assert_warned_once(pooled["warnings"], values, "batch --json pooled")
    first = document["records"][0]
    values = {name: p["value"] for name, p in first["parameters"].items()}
    _assert_warned_once(first["warnings"], values, "batch --json record 1")
    printed = [line for line in captured.out.splitlines() if PASSIVE_TEXT in line]
    expected = [f"warning: pooled: {m}" for m in pooled["warnings"]]
    expected += [
        f"warning: record 1 ({paths[0]}): {m}" for m in first["warnings"] if PASSIVE_TEXT in m
    ]
    assert printed == expected, captured.out
    assert PASSIVE_TEXT not in captured.err, captured.err
