"""An HDF5 record with the rig's dataset names (``Load`` kN, ``Accel Z`` V, ``LVDT`` mm)
read with --channel options streams chunk by chunk when the mapping resolves unread,
and gives the record read whole's result; otherwise it is read whole, as before."""

from __future__ import annotations

import json

import numpy as np
import pytest

from forcestate.errors import InputError
from forcestate.excitation import modulated_sine
from forcestate.simulate import measure, simulate

h5py = pytest.importorskip("h5py")

TERMS = "k1,b1,k3,f_f"
MASS = 0.9
RTOL = 1e-9
FS = 1000.0
LOAD_OFFSET = 0.25  # [kN] the load cell's zero reading
SENSITIVITY = 0.1  # [V/g] of the accelerometer
G = 9.80665  # [m/s^2]
CHANNELS = (
    f"force=Load:kN,sign=-1,offset={LOAD_OFFSET}",
    "acceleration=Accel Z,sensitivity=100 mV/g",  # its unit (V) from the attribute
    "displacement=LVDT",  # mm, from the attribute
)
OPTIONS = {"channels": CHANNELS, "strict": True}


def simulated_record():
    """The cubic + Coulomb joint of these tests, 5001 noisy samples."""
    ex = modulated_sine(10.0, 100.0, 50, FS)
    sim = simulate({"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10, "f_f": 5.0}, MASS, ex.force, FS)
    noise = {"force": 0.01, "acceleration": 0.01, "displacement": 0.01}
    return measure(sim, noise=noise, rng=np.random.default_rng(7))


@pytest.fixture(scope="module")
def recording():
    return simulated_record()


def _write_daq(path, recording, *, rate_attribute=True, time=False, column_shape=None):
    """The record as a DAQ writes it: the rig's names and units, a distractor channel,
    ``Load`` chunked and compressed (read through h5py), the others contiguous."""
    n = recording.n_samples
    with h5py.File(path, "w") as handle:
        if rate_attribute:
            handle.attrs["sample_rate"] = FS
        load = handle.create_dataset(
            "Load", data=LOAD_OFFSET - recording.force / 1e3, chunks=(700,), compression="gzip"
        )
        load.attrs["unit"] = "kN"
        accel = handle.create_dataset("Accel Z", data=recording.acceleration / G * SENSITIVITY)
        accel.attrs["unit"] = "V"
        lvdt = recording.displacement * 1e3
        lvdt = handle.create_dataset("LVDT", data=lvdt if column_shape is None else lvdt[:, None])
        lvdt.attrs["units"] = "mm"
        handle.create_dataset("Temperature", data=np.full(n, 21.5)).attrs["unit"] = "degC"
        if time:
            handle.create_dataset("time", data=np.arange(n) / FS)
    return path


@pytest.fixture
def daq(recording, tmp_path):
    return _write_daq(tmp_path / "daq.h5", recording)


@pytest.fixture
def no_whole_read(monkeypatch):
    """Reading the record whole fails the test (the streamed path must not)."""
    import forcestate.io

    def refuse(*args, **kwargs):
        raise AssertionError("the record was read whole")

    monkeypatch.setattr(forcestate.io, "read_recording", refuse)


def _assert_same_fit(reference, streamed, err):
    names = list(reference.model.values())
    assert list(streamed.model.values()) == names, err
    for what in ("value", "stderr"):
        np.testing.assert_allclose(
            [getattr(streamed.model.parameters[n], what) for n in names],
            [getattr(reference.model.parameters[n], what) for n in names],
            rtol=RTOL,
            atol=0.0,
            err_msg=f"{err}: {what}",
        )
    np.testing.assert_allclose(
        streamed.fit.rms_residual,
        reference.fit.rms_residual,
        rtol=RTOL,
        atol=0.0,
        err_msg=f"{err}: RMS residual [N]",
    )


def _run(main, capsys, args):
    code = main(args)
    captured = capsys.readouterr()
    return code, captured.err.strip().splitlines(), captured.out


def cli_documents(main, capsys, tmp_path, runs: dict) -> dict:
    """Each run's ``--json`` document by name (a ``batch`` run's only record); every run
    must succeed."""
    documents = {}
    for name, args in runs.items():
        out = tmp_path / f"{name}.json"
        code, err, _ = _run(main, capsys, [*args, "--json", str(out)])
        assert code == 0, (name, err)
        document = json.loads(out.read_text())
        documents[name] = document["records"][0] if args[0] == "batch" else document
    return documents


def _channel_args(channels=CHANNELS):
    return [arg for channel in channels for arg in ("--channel", channel)]


@pytest.mark.parametrize("chunk_size", [1000, 4096])
def test_mapped_hdf5_streams_as_read_whole(recording, daq, no_whole_read, chunk_size):
    """identify_stream on the mapped record, read lazily in SI, equals identify on it
    read whole: parameters, stderr, RMS residual, the JSON channels; spans bitwise."""
    import forcestate
    from forcestate.io.hdf5 import DirectSpans
    from forcestate.io.readers import read_recording  # not the one no_whole_read refuses
    from forcestate.stream import identify_stream
    from forcestate.stream.layout import ScaledColumn
    from forcestate.stream.mapped import record_source

    whole = read_recording(daq, channels=list(CHANNELS))
    reference = forcestate.identify(whole, mass=MASS, terms=TERMS, estimator="observer")
    np.testing.assert_allclose(
        reference.model.values()["k1"], 1.0e5, rtol=0.02, err_msg="k1 in N/m (units applied)"
    )
    source = record_source(daq, OPTIONS)
    try:
        for role, kind in (("force", h5py.Dataset), ("acceleration", DirectSpans)):
            column = source.arrays[role]
            assert isinstance(column, ScaledColumn), (role, type(column))
            assert isinstance(column.column, kind), (role, type(column.column))
        assert isinstance(source.arrays["displacement"].column, DirectSpans)
        for role in ("force", "acceleration", "displacement"):
            for lo, hi in ((0, 1), (999, 2345), (4000, 5000)):
                np.testing.assert_array_equal(
                    source.read(role, lo, hi),
                    getattr(whole, role)[lo:hi],
                    err_msg=f"{role}[{lo}:{hi}] streamed vs read whole (bitwise)",
                )
        streamed = identify_stream(source, mass=MASS, terms=TERMS, chunk_size=chunk_size)
    finally:
        source.close()
    _assert_same_fit(reference, streamed, f"chunk {chunk_size}")
    document = streamed.to_dict()["recording"]
    assert document["channels"] == whole.to_dict()["channels"]
    assert document["n_samples"] == whole.n_samples == recording.n_samples
    assert document["sample_rate"]["value"] == whole.sample_rate == FS
    force = {c["role"]: c for c in document["channels"]}["force"]
    assert (force["name"], force["unit_in_file"], force["scale_to_si"]) == ("Load", "kN", -1e3)
    assert force["offset"] == LOAD_OFFSET * -1e3, force


def test_cli_mapped_runs_equal_in_memory(recording, daq, tmp_path, capsys):
    """`identify --channel ... --chunk-size 1000`, a channel map and `batch`: the
    in-memory run's parameters (1e-9) and channels."""
    from forcestate.cli import main

    toml = tmp_path / "rig.toml"
    toml.write_text(
        f'[force]\nchannel = "Load"\nunit = "kN"\nsign = -1\noffset = {LOAD_OFFSET}\n'
        '[acceleration]\nchannel = "Accel Z"\nsensitivity = "100 mV/g"\n'
        '[displacement]\nchannel = "LVDT"\n'
    )
    base = ["--mass", str(MASS), "--terms", TERMS, "--quiet"]
    runs = {
        "memory": ["identify", str(daq), *base, *_channel_args()],
        "chunked": ["identify", str(daq), *base, *_channel_args(), "--chunk-size", "1000"],
        "map": ["identify", str(daq), *base, "--channel-map", str(toml), "--chunk-size", "1000"],
        "batch": ["batch", str(daq), *base, *_channel_args(), "--chunk-size", "1000"],
    }
    documents = cli_documents(main, capsys, tmp_path, runs)
    reference = documents["memory"]
    names = sorted(reference["parameters"])
    for name, document in documents.items():
        assert sorted(document["parameters"]) == names, name
        np.testing.assert_allclose(
            [document["parameters"][n]["value"] for n in names],
            [reference["parameters"][n]["value"] for n in names],
            rtol=RTOL,
            atol=0.0,
            err_msg=f"{name} vs in memory",
        )
        assert document["recording"]["channels"] == reference["recording"]["channels"], name


def test_mapped_source_reads_no_whole_record(daq, no_whole_read):
    """Through the API and `streams_mapped`: the mapping resolves without a whole read."""
    from forcestate.stream.mapped import record_source, streams_mapped

    assert streams_mapped(daq, OPTIONS)
    record_source(daq, OPTIONS).close()
    lenient = record_source(daq, {**OPTIONS, "strict": False, "sample_rate": FS})
    lenient.close()


@pytest.mark.parametrize(
    ("channels", "phrase"),
    [
        (("force=Lod:kN", *CHANNELS[1:]), "no channel 'Lod' for force; the file has"),
        ((*CHANNELS[:2], "displacement=LVDT:kN"), "unit 'kN' is a force"),
        ((*CHANNELS[:2], "displacement=Load"), "is mapped to both force and displacement"),
    ],
)
def test_bad_mapping_is_refused_alike(daq, capsys, channels, phrase):
    """An unknown dataset, a unit of the wrong dimension, one dataset for two roles: the
    same one line streamed (API and CLI, refused before any read) and in memory."""
    from forcestate.cli import main
    from forcestate.io import read_recording
    from forcestate.stream.mapped import record_source

    with pytest.raises(InputError) as whole:
        read_recording(daq, channels=list(channels))
    with pytest.raises(InputError) as streamed:
        record_source(daq, {"channels": channels, "strict": True})
    assert str(streamed.value) == str(whole.value) and phrase in str(whole.value)
    base = ["--mass", str(MASS), "--terms", TERMS, "--quiet", *_channel_args(channels)]
    messages = []
    for extra in ([], ["--chunk-size", "1000"]):
        code, err, _ = _run(main, capsys, ["identify", str(daq), *base, *extra])
        assert code == 2 and len(err) == 1, (extra, err)
        messages.append(err[0])
    assert messages[0] == messages[1] and phrase in messages[0], messages


def test_wrong_unit_magnitude_is_refused_alike(recording, tmp_path, capsys):
    """LVDT in mm without its unit: refused in the same words streamed and in memory
    (naming the file's channel), a warning with --lenient in both."""
    from forcestate.cli import main

    path = _write_daq(tmp_path / "daq.h5", recording)
    with h5py.File(path, "r+") as handle:
        del handle["LVDT"].attrs["units"]
    base = ["identify", str(path), "--mass", str(MASS), "--terms", TERMS, "--quiet"]
    base += _channel_args()
    messages = []
    for extra in ([], ["--chunk-size", "1000"]):
        code, err, _ = _run(main, capsys, [*base, *extra])
        assert code == 2 and len(err) == 1, (extra, err)
        messages.append(err[0])
    assert messages[0] == messages[1] and "LVDT" in messages[0], messages
    warnings = []
    for extra in ([], ["--chunk-size", "1000"]):
        out = tmp_path / "out.json"
        code, err, _ = _run(main, capsys, [*base, *extra, "--lenient", "--json", str(out)])
        assert code == 0, (extra, err)
        warnings.append(json.loads(out.read_text())["recording"]["warnings"])
    assert any("suggests mm vs m" in w and "LVDT" in w for w in warnings[1]), warnings
    assert set(warnings[1]) <= set(warnings[0]), warnings


@pytest.mark.parametrize(
    ("layout", "options"),
    [
        ({"column_shape": "n1"}, OPTIONS),  # LVDT of shape (n, 1)
        ({}, {**OPTIONS, "format": "csv"}),  # another reader (which refuses the file)
    ],
)
def test_records_needing_a_whole_read_fall_back(recording, tmp_path, layout, options):
    """A 2-D column, another format: read whole, the in-memory result (or its refusal)
    unchanged (a time dataset is read in spans: tests/test_stream_time_column.py)."""
    import forcestate
    from forcestate.io import read_recording
    from forcestate.stream import identify_stream
    from forcestate.stream.mapped import record_source, streams_mapped

    path = _write_daq(tmp_path / "daq.h5", recording, **layout)
    assert not streams_mapped(path, options)
    read = {key: value for key, value in options.items() if key != "channels"}
    try:
        whole = read_recording(path, channels=list(CHANNELS), **read)
    except InputError as refusal:
        with pytest.raises(InputError) as streamed:
            record_source(path, options)
        assert str(streamed.value) == str(refusal), layout
        return
    reference = forcestate.identify(whole, mass=MASS, terms=TERMS, estimator="observer")
    source = record_source(path, options)
    try:
        assert all(isinstance(c, np.ndarray) for c in source.arrays.values()), layout
        streamed = identify_stream(source, mass=MASS, terms=TERMS, chunk_size=1000)
    finally:
        source.close()
    _assert_same_fit(reference, streamed, f"fallback {layout}")
    assert streamed.to_dict()["recording"]["channels"] == whole.to_dict()["channels"]


def test_large_mapped_record_streams_automatically(recording, daq, tmp_path, capsys, monkeypatch):
    """Over the size threshold, `identify --channel ...` streams the file (no
    --chunk-size) when the mapping resolves, its time base from a time dataset too; with
    --format it is read whole first (then streamed from memory, as any large record read
    whole)."""
    import forcestate.cli_stream as cli_stream
    from forcestate.cli import main

    monkeypatch.setattr(cli_stream, "STREAM_THRESHOLD_BYTES", 0)
    timed = _write_daq(tmp_path / "timed.h5", recording, rate_attribute=False, time=True)
    runs = {"file": (daq, []), "read whole": (daq, ["--format", "hdf5"])}
    runs["time dataset"] = (timed, [])
    for name, (path, extra) in runs.items():
        args = ["identify", str(path), "--mass", str(MASS), "--terms", TERMS, *extra]
        code, err, out = _run(main, capsys, [*args, *_channel_args()])
        assert code == 0, (name, err)
        whole = name == "read whole"
        expected = f"streaming: {path} holds" if whole else f"streaming: {path} is "
        assert out.startswith(expected), (name, out[:200])


def test_zarr_takes_channel_options_and_refuses_format(recording, tmp_path):
    """A Zarr record is mapped by --channel (tests/test_stream_zarr_mapped.py); --format
    and a name it lacks are refused in one line."""
    zarr = pytest.importorskip("zarr", reason="zarr is not installed")
    from forcestate.stream.mapped import record_source

    path = tmp_path / "rec.zarr"
    group = zarr.open_group(str(path), mode="w")
    group.attrs["sample_rate"] = FS
    for role in ("force", "acceleration", "displacement"):
        group.create_array(role, data=getattr(recording, role), chunks=(256,))
    source = record_source(path, {"channels": ("force=force",), "strict": True})
    try:
        np.testing.assert_array_equal(
            source.read("force", 0, 300), recording.force[:300], err_msg="force mapped"
        )
    finally:
        source.close()
    with pytest.raises(InputError, match=r"--format does not apply"):
        record_source(path, {"channels": ("force=force",), "format": "hdf5", "strict": True})
    with pytest.raises(InputError, match=r"no channel 'Load' for force"):
        record_source(path, {"channels": ("force=Load",), "strict": True})
