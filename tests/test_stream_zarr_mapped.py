"""A Zarr record with the rig's array names (``Load`` kN, ``Accel Z`` V, ``LVDT`` mm)
read with --channel/--channel-map: mapped by the HDF5 mapped path's rules
(:func:`forcestate.stream.mapped.resolve_table`), streamed chunk by chunk, and equal to
the same record written as an HDF5 DAQ file (streamed and read whole); what cannot be
read unread is refused in one line, as there is no whole reader for Zarr."""

from __future__ import annotations

import json

import numpy as np
import pytest

from forcestate.errors import InputError
from test_stream_mapped import (
    CHANNELS,
    FS,
    LOAD_OFFSET,
    MASS,
    OPTIONS,
    RTOL,
    TERMS,
    _assert_same_fit,
    _channel_args,
    _run,
    _write_daq,
    cli_documents,
    simulated_record,
)

h5py = pytest.importorskip("h5py")
zarr = pytest.importorskip("zarr", reason="zarr is not installed")


@pytest.fixture(scope="module")
def recording():
    return simulated_record()


def _zarr_of(h5_path, path, *, two_d=False):
    """The HDF5 DAQ file's datasets as a Zarr group: the same names, values and
    attributes (``sample_rate`` on the root, ``unit``/``units`` on the arrays)."""
    with h5py.File(h5_path, "r") as handle:  # read first: h5py's iterators hold its lock
        root = {key: float(value) for key, value in handle.attrs.items()}
        datasets = {
            name: (dataset[()], {key: str(value) for key, value in dataset.attrs.items()})
            for name, dataset in handle.items()
        }
    group = zarr.open_group(str(path), mode="w")
    group.attrs.update(root)
    for name, (values, attributes) in datasets.items():
        if two_d and name == "LVDT":
            values = values[:, None]
        array = group.create_array(name, data=values, chunks=(700, *values.shape[1:]))
        array.attrs.update(attributes)
    return path


@pytest.fixture
def daq(recording, tmp_path):
    return _write_daq(tmp_path / "daq.h5", recording)


@pytest.fixture
def store(daq, tmp_path):
    return _zarr_of(daq, tmp_path / "rec.zarr")


def test_mapped_zarr_equals_mapped_hdf5_and_read_whole(daq, store):
    """identify_stream on the mapped Zarr record equals it on the mapped HDF5 file and
    identify on the HDF5 file read whole: parameters, stderr, RMS, JSON channels."""
    import forcestate
    from forcestate.io import read_recording
    from forcestate.stream import identify_stream
    from forcestate.stream.layout import ScaledColumn
    from forcestate.stream.mapped import record_source

    whole = read_recording(daq, channels=list(CHANNELS))
    reference = forcestate.identify(whole, mass=MASS, terms=TERMS, estimator="observer")
    results, documents = {}, {}
    for name, path in (("zarr", store), ("hdf5", daq)):
        source = record_source(path, OPTIONS)
        try:
            if name == "zarr":
                for role in ("force", "acceleration", "displacement"):
                    column = source.arrays[role]
                    assert isinstance(column, ScaledColumn), (role, type(column))
                    assert isinstance(column.column, zarr.Array), (role, type(column.column))
                    for lo, hi in ((0, 1), (699, 2345), (4000, whole.n_samples)):
                        np.testing.assert_array_equal(
                            source.read(role, lo, hi),
                            getattr(whole, role)[lo:hi],
                            err_msg=f"{role}[{lo}:{hi}] Zarr streamed vs HDF5 read whole",
                        )
            results[name] = identify_stream(source, mass=MASS, terms=TERMS, chunk_size=1000)
        finally:
            source.close()
        documents[name] = results[name].to_dict()["recording"]
    _assert_same_fit(results["hdf5"], results["zarr"], "Zarr vs HDF5 mapped")
    _assert_same_fit(reference, results["zarr"], "Zarr mapped vs HDF5 read whole")
    expected = whole.to_dict()
    for name, document in documents.items():
        assert document["channels"] == expected["channels"], name
        assert document["n_samples"] == expected["n_samples"], name
        assert document["sample_rate"] == expected["sample_rate"], name
    force = {c["role"]: c for c in documents["zarr"]["channels"]}["force"]
    assert (force["name"], force["unit_in_file"], force["scale_to_si"]) == ("Load", "kN", -1e3)
    assert force["offset"] == LOAD_OFFSET * -1e3, force


def test_cli_zarr_mapped_equals_hdf5(daq, store, tmp_path, capsys):
    """`identify REC.zarr --channel ...` (and a channel map, and batch) equals
    `identify DAQ.h5 --channel ...` in memory to 1e-9, the same JSON channels."""
    from forcestate.cli import main

    toml = tmp_path / "rig.toml"
    toml.write_text(
        f'[force]\nchannel = "Load"\nunit = "kN"\nsign = -1\noffset = {LOAD_OFFSET}\n'
        '[acceleration]\nchannel = "Accel Z"\nsensitivity = "100 mV/g"\n'
        '[displacement]\nchannel = "LVDT"\n'
    )
    base = ["--mass", str(MASS), "--terms", TERMS, "--quiet"]
    runs = {
        "hdf5": ["identify", str(daq), *base, *_channel_args()],
        "zarr": ["identify", str(store), *base, *_channel_args()],
        "zarr chunked": ["identify", str(store), *base, *_channel_args(), "--chunk-size", "700"],
        "zarr map": ["identify", str(store), *base, "--channel-map", str(toml)],
        "zarr batch": ["batch", str(store), *base, *_channel_args()],
    }
    documents = cli_documents(main, capsys, tmp_path, runs)
    reference = documents["hdf5"]
    names = sorted(reference["parameters"])
    for name, document in documents.items():
        assert sorted(document["parameters"]) == names, name
        for what in ("value", "stderr"):
            np.testing.assert_allclose(
                [document["parameters"][n][what] for n in names],
                [reference["parameters"][n][what] for n in names],
                rtol=RTOL,
                atol=0.0,
                err_msg=f"{name} vs HDF5 in memory: {what}",
            )
        assert document["recording"]["channels"] == reference["recording"]["channels"], name
    assert documents["zarr"]["recording"]["source"] == str(store)


@pytest.mark.parametrize(
    ("channels", "phrase", "channel"),
    [
        (("force=Lod:kN", *CHANNELS[1:]), "no channel 'Lod' for force; the file has", "force"),
        ((*CHANNELS[:2], "displacement=LVDT:kN"), "unit 'kN' is a force", "LVDT"),
    ],
)
def test_bad_zarr_mapping_is_refused_in_one_line(daq, store, capsys, channels, phrase, channel):
    """An unknown name, a unit of another dimension: one line naming the record and the
    channel, exit 2, in the HDF5 mapped path's words."""
    from forcestate.cli import main
    from forcestate.stream.mapped import record_source

    with pytest.raises(InputError) as hdf5:
        record_source(daq, {"channels": channels, "strict": True})
    with pytest.raises(InputError) as streamed:
        record_source(store, {"channels": channels, "strict": True})
    assert str(streamed.value) == str(hdf5.value).replace(str(daq), str(store))
    base = ["--mass", str(MASS), "--terms", TERMS, "--quiet", *_channel_args(channels)]
    for command in ("identify", "batch"):
        code, err, _ = _run(main, capsys, [command, str(store), *base])
        assert code == 2 and len(err) == 1, (command, err)
        assert f"{store}: channel '{channel}': " in err[0] and phrase in err[0], err


def test_unmappable_zarr_is_refused_naming_why(daq, recording, tmp_path, capsys):
    """A 2-D array, a role not mapped: one line naming the reason (no whole reader to
    fall back to), exit 2 (a time array is read in spans:
    tests/test_stream_time_column.py)."""
    from forcestate.cli import main
    from forcestate.stream.mapped import record_source

    column = _zarr_of(daq, tmp_path / "column.zarr", two_d=True)
    plain = _zarr_of(daq, tmp_path / "plain.zarr")
    cases = {
        "'LVDT' has shape (5001, 1), not 1-D": (column, CHANNELS),
        "no acceleration channel": (plain, (CHANNELS[0], CHANNELS[2])),
    }
    for phrase, (path, channels) in cases.items():
        with pytest.raises(InputError, match="cannot be read unread") as refusal:
            record_source(path, {"channels": channels, "strict": True})
        assert phrase in str(refusal.value) and str(refusal.value).startswith(f"{path}: ")
        args = ["identify", str(path), "--mass", str(MASS), "--terms", TERMS, "--quiet"]
        code, err, _ = _run(main, capsys, [*args, *_channel_args(channels)])
        assert code == 2 and len(err) == 1 and err[0].endswith(str(refusal.value)), err


def test_zarr_format_refused_rate_and_lenient_honoured(store, capsys, tmp_path):
    """--format csv with a Zarr record: one line, exit 2; a disagreeing --sample-rate is
    refused as for HDF5, an agreeing one and --lenient are honoured."""
    from forcestate.cli import main

    base = ["identify", str(store), "--mass", str(MASS), "--terms", TERMS, "--quiet"]
    base += _channel_args()
    code, err, _ = _run(main, capsys, [*base, "--format", "csv"])
    assert code == 2 and len(err) == 1 and f"{store}: " in err[0], err
    assert "--format does not apply" in err[0], err
    code, err, _ = _run(main, capsys, [*base, "--sample-rate", "500"])
    assert code == 2 and len(err) == 1, err
    assert "gives 1000 Hz but a sample rate of 500 Hz was stated" in err[0], err
    for extra in (["--sample-rate", str(FS)], ["--lenient"]):
        out = tmp_path / "out.json"
        code, err, _ = _run(main, capsys, [*base, *extra, "--json", str(out)])
        assert code == 0, (extra, err)
        assert json.loads(out.read_text())["recording"]["sample_rate"]["value"] == FS
