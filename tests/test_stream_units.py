"""A record in the streaming layout is read in the units its datasets state, streamed as
in memory; a Zarr record refuses the reader options it cannot take, in one line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from forcestate.errors import InputError

h5py = pytest.importorskip("h5py")

TERMS = "k1,b1,k3,f_f"
RTOL = 1e-9
# stored value = SI value * factor, with the unit attribute stating it
STORED = {"force": (1e-3, "kN"), "acceleration": (1.0, None), "displacement": (1e3, "mm")}


@pytest.fixture(scope="module")
def recording(stream_recording):
    return stream_recording  # conftest's cubic + Coulomb joint


def _zarr():
    return pytest.importorskip("zarr", reason="zarr is not installed: the Zarr cases need it")


def _write(path, recording, units=STORED, unit_key="unit"):
    """The record in the streaming layout, each channel stored in the unit ``units`` gives."""
    if path.suffix == ".zarr":
        group = _zarr().open_group(str(path), mode="w")
        group.attrs["sample_rate"] = recording.sample_rate
        for role, (factor, unit) in units.items():
            array = group.create_array(role, data=getattr(recording, role) * factor, chunks=(256,))
            if unit is not None:
                array.attrs[unit_key] = unit
        return path
    with h5py.File(path, "w") as handle:
        handle.attrs["sample_rate"] = recording.sample_rate
        for role, (factor, unit) in units.items():
            dataset = handle.create_dataset(role, data=getattr(recording, role) * factor)
            if unit is not None:
                dataset.attrs[unit_key] = unit
    return path


def _values(document):
    return {name: entry["value"] for name, entry in document["parameters"].items()}


def _assert_same_parameters(reference, other, err):
    names = sorted(reference)
    assert sorted(other) == names, err
    np.testing.assert_allclose(
        [other[n] for n in names], [reference[n] for n in names], rtol=RTOL, atol=0.0, err_msg=err
    )


def _run(main, capsys, args):
    code = main(args)
    captured = capsys.readouterr()
    return code, captured.err.strip().splitlines()


@pytest.mark.parametrize("unit_key", ["unit", "units"])
def test_hdf5_units_are_read_alike_streamed_and_in_memory(recording, tmp_path, unit_key):
    """kN force and mm displacement: the streamed API equals the in-memory read of the
    same file, and the source reads SI values."""
    from forcestate.io import read_recording
    from forcestate.pipeline import identify
    from forcestate.stream import identify_stream, open_source

    path = _write(tmp_path / "rec.h5", recording, unit_key=unit_key)
    whole = read_recording(path)
    reference = identify(whole, mass=0.9, terms=TERMS, estimator="observer")
    streamed = identify_stream(path, mass=0.9, terms=TERMS, chunk_size=500)
    _assert_same_parameters(
        reference.model.values(), streamed.model.values(), "streamed vs in-memory, kN/mm file"
    )
    np.testing.assert_allclose(
        streamed.model.values()["k1"], 1.0e5, rtol=0.01, err_msg="k1 in N/m (not kN/mm)"
    )
    assert streamed.to_dict()["recording"]["channels"] == whole.to_dict()["channels"]
    source = open_source(path)
    try:
        np.testing.assert_allclose(
            source.read("force", 100, 200),
            whole.force[100:200],
            rtol=0.0,
            atol=0.0,
            err_msg="force read in SI",
        )
    finally:
        source.close()


@pytest.mark.parametrize("suffix", [".h5", ".zarr"])
def test_cli_streamed_json_equals_in_memory_json(recording, tmp_path, capsys, suffix):
    """`identify --chunk-size` and `batch` on a kN/mm file: the in-memory parameters and
    channel units (a Zarr record, streamed only, against the same record in HDF5)."""
    from forcestate.cli import main

    h5 = _write(tmp_path / "rec.h5", recording)
    path = h5 if suffix == ".h5" else _write(tmp_path / "rec.zarr", recording)
    base = ["--mass", "0.9", "--terms", TERMS, "--quiet"]
    documents = {}
    runs = {
        "memory": ["identify", str(h5), *base],
        "chunked": ["identify", str(path), *base, "--chunk-size", "100"],
        "batch": ["batch", str(path), *base],
    }
    for name, args in runs.items():
        out = tmp_path / f"{name}.json"
        assert main([*args, "--json", str(out)]) == 0, args
        documents[name] = json.loads(out.read_text())
    documents["batch"] = documents["batch"]["records"][0]
    reference = documents["memory"]
    expected = {"force": ("kN", 1000.0), "displacement": ("mm", 1e-3)}
    for name, document in documents.items():
        _assert_same_parameters(_values(reference), _values(document), f"{name} vs memory")
        channels = {c["role"]: c for c in document["recording"]["channels"]}
        for role, (unit, scale) in expected.items():
            assert channels[role]["unit_in_file"] == unit, (name, channels)
            assert channels[role]["scale_to_si"] == scale, (name, channels)
    assert documents["chunked"]["recording"]["channels"] == reference["recording"]["channels"]


@pytest.mark.parametrize(
    ("unit", "phrase"),
    [
        ("furlong", "unknown unit 'furlong'"),
        ("mm", "unit 'mm' is a length, but the channel is force"),
        ("V", "values in V need a sensitivity"),
    ],
)
def test_bad_units_are_refused_alike(recording, tmp_path, capsys, unit, phrase):
    from forcestate.cli import main

    units = {**STORED, "force": (1.0, unit)}
    h5 = _write(tmp_path / "rec.h5", recording, units)
    base = ["--mass", "0.9", "--terms", TERMS, "--quiet"]
    messages = []
    for args in (
        ["identify", str(h5), *base],
        ["identify", str(h5), *base, "--chunk-size", "100"],
        ["batch", str(h5), *base],
    ):
        code, err = _run(main, capsys, args)
        assert code == 2 and len(err) == 1, (args, err)
        messages.append(err[0])
    assert phrase in messages[0] and "channel 'force'" in messages[0], messages
    assert messages[1] == messages[0] == messages[2]
    try:
        _zarr()
    except pytest.skip.Exception:
        return
    zarr_path = _write(tmp_path / "rec.zarr", recording, units)
    code, err = _run(main, capsys, ["identify", str(zarr_path), *base])
    assert code == 2 and err == [messages[0].replace(str(h5), str(zarr_path))], err


def test_zarr_refuses_the_options_it_cannot_take(recording, tmp_path, capsys):
    """--format / a disagreeing --sample-rate / a --channel or --channel-map naming an
    array it lacks: one line, exit 2; an agreeing --sample-rate, --lenient, --channel
    and --channel-map naming its arrays are honoured."""
    _zarr()
    from forcestate.cli import main

    path = _write(tmp_path / "rec.zarr", recording)
    toml = tmp_path / "map.toml"
    toml.write_text('[force]\nchannel = "force"\n')
    unknown = tmp_path / "unknown.toml"
    unknown.write_text('[force]\nchannel = "Load"\n')
    base = ["--mass", "0.9", "--terms", TERMS, "--quiet"]
    refused = {
        "channel 'force': no channel 'Lod' for force": ["--channel", "force=Lod", "--lenient"],
        "channel 'force': no channel 'Load' for force": ["--channel-map", str(unknown)],
        "--format does not apply": ["--format", "hdf5"],
        "the file's sample rate gives 1000 Hz but a sample rate of 500 Hz was stated": [
            "--sample-rate",
            "500",
        ],
    }
    for command in ("identify", "batch"):
        for phrase, extra in refused.items():
            out = tmp_path / "out.json"
            code, err = _run(main, capsys, [command, str(path), *base, *extra, "--json", str(out)])
            assert code == 2 and len(err) == 1, (command, extra, err)
            assert f"{path}: " in err[0] and phrase in err[0], (command, extra, err)
            assert not out.exists()
    honoured = (["--sample-rate", "1000"], ["--lenient"], ["--channel", "force=force"])
    for extra in (*honoured, ["--channel-map", str(toml)]):
        code, err = _run(main, capsys, ["identify", str(path), *base, *extra])
        assert code == 0, (extra, err)


def test_zarr_reader_options_through_the_api(recording, tmp_path):
    _zarr()
    from forcestate.stream.mapped import record_source

    path = _write(tmp_path / "rec.zarr", recording)
    with pytest.raises(InputError, match=r"--format does not apply"):
        record_source(path, {"channels": ("force=force",), "format": "hdf5", "strict": True})
    with pytest.raises(InputError, match="500 Hz was stated"):
        record_source(path, {"channels": (), "strict": True, "sample_rate": 500.0})
    source = record_source(path, {"channels": (), "strict": True, "sample_rate": 1000.0})
    try:
        assert source.sample_rate == 1000.0
    finally:
        source.close()


def test_lenient_zarr_keeps_the_magnitude_warning(recording, tmp_path, capsys):
    """A displacement in mm without a unit attribute: refused, or with --lenient a warning
    in the JSON, as the HDF5 record read whole."""
    _zarr()
    from forcestate.cli import main

    units = {**STORED, "displacement": (1e3, None)}
    path = _write(tmp_path / "rec.zarr", recording, units)
    h5 = _write(tmp_path / "rec.h5", recording, units)
    base = ["--mass", "0.9", "--terms", TERMS, "--quiet"]
    code, err = _run(main, capsys, ["identify", str(path), *base])
    assert code == 2 and len(err) == 1 and "suggests mm vs m" in err[0], err
    warnings = {}
    for name, record in (("zarr", path), ("h5", h5)):
        out = tmp_path / f"{name}.json"
        code, err = _run(
            main, capsys, ["identify", str(record), *base, "--lenient", "--json", str(out)]
        )
        assert code == 0, err
        warnings[name] = json.loads(out.read_text())["recording"]["warnings"]
    assert any("suggests mm vs m" in w for w in warnings["zarr"]), warnings
    assert any("suggests mm vs m" in w for w in warnings["h5"]), warnings


def test_zarr_where_only_in_memory_reading_is_possible(recording, tmp_path, capsys):
    _zarr()
    from forcestate.cli import main

    path = _write(tmp_path / "rec.zarr", recording)
    base = ["--mass", "0.9", "--terms", TERMS, "--quiet"]
    cases = {
        "which does not do --estimator none": ["identify", str(path), *base, "--estimator", "none"],
        "which does not do --refine": ["identify", str(path), *base, "--refine", "simulation"],
        "read by the streaming engine only": ["identify", str(path), str(path), *base],
    }
    for phrase, args in cases.items():
        code, err = _run(main, capsys, args)
        assert code == 2 and len(err) == 1, (args, err)
        assert phrase in err[0] and "is a folder" not in err[0], (args, err)
