"""A time dataset in a streamed record (HDF5 layout, HDF5 mapped by --channel, Zarr) is
read in spans for the time base with the in-memory rules: the same rate bitwise, the
same warnings, gaps and contradicting rates refused in the same words; never ignored."""

from __future__ import annotations

import numpy as np
import pytest

from forcestate.errors import InputError
from test_stream_source_checks import BASE, FS, _columns, run, write_h5, write_zarr

h5py = pytest.importorskip("h5py")


def _time(n: int, start: float = 0.0, jitter: float = 0.0) -> np.ndarray:
    rng = np.random.default_rng(4)
    return start + np.arange(n) / FS + rng.uniform(-jitter, jitter, size=n) / FS


@pytest.fixture
def no_whole_read(monkeypatch):
    """Reading the record whole fails the test (the streamed path must not)."""
    import forcestate.io

    def refuse(*args, **kwargs):
        raise AssertionError("the record was read whole")

    monkeypatch.setattr(forcestate.io, "read_recording", refuse)


def _streamed_and_whole(path, options=None):
    """(the streamed source's rate, start, warnings), (the record read whole's)."""
    from forcestate.io import read_recording
    from forcestate.stream.mapped import record_source

    options = {"strict": True, **(options or {})}
    whole = read_recording(path, **options) if str(path).endswith(".h5") else None
    source = record_source(path, options)
    try:
        streamed = (source.sample_rate, source.start_time, source.describe().warnings)
    finally:
        source.close()
    return streamed, whole


@pytest.mark.parametrize("rate_attribute", [False, True])
@pytest.mark.parametrize("start", [0.0, 12.5])
def test_the_time_base_streamed_is_the_one_read_whole(
    stream_recording, tmp_path, rate_attribute, start
):
    """The rate and start of a jittering time dataset, with or without an agreeing root
    rate: bitwise as read whole, with its jitter warning; read in spans, never whole."""
    columns = _columns(stream_recording, time=_time(3001, start, jitter=0.05))
    attrs = {"sample_rate": FS} if rate_attribute else {}
    path = write_h5(tmp_path / "rec.h5", columns, attrs=attrs)
    streamed, whole = _streamed_and_whole(path)
    assert streamed == (whole.sample_rate, whole.start_time, whole.warnings)
    assert any("jitters by up to" in w for w in whole.warnings), whole.warnings
    assert streamed[1] == pytest.approx(start, abs=0.1 / FS)  # the first time, jittered


def test_a_time_dataset_is_not_read_whole(stream_recording, tmp_path, no_whole_read):
    from forcestate.stream.mapped import record_source, streams_mapped

    path = write_h5(tmp_path / "rec.h5", _columns(stream_recording, time=_time(3001)), attrs={})
    assert streams_mapped(path, {})
    record_source(path).close()


def _gap(recording):
    keep = np.ones(3001, bool)
    keep[1000:1040] = False
    columns = _columns(recording, time=_time(3001))
    return {name: values[keep] for name, values in columns.items()}


TIMED = {  # file -> (columns, root attributes, extra options, the phrase of the refusal)
    "gap": (_gap, {}, [], "time has 1 gap(s), the first after sample 999"),
    "root rate": (
        lambda r: _columns(r, time=_time(3001)),
        {"sample_rate": 2 * FS},
        [],
        "the time column 'time' gives 1000 Hz but a sample rate of 2000 Hz was stated by the file",
    ),
    "stated rate": (
        lambda r: _columns(r, time=_time(3001)),
        {},
        ["--sample-rate", "500"],
        "the time column 'time' gives 1000 Hz but a sample rate of 500 Hz was stated",
    ),
    "NaN time": (
        lambda r: _columns(r, time=np.where(np.arange(3001) == 2500, np.nan, _time(3001))),
        {},
        [],
        "channel 'time': 1 non-finite value(s) (1 NaN, 0 inf) of 3001, at sample(s) 2500",
    ),
    "short time": (
        lambda r: _columns(r, time=_time(3000)),
        {},
        [],
        "channel 'time': has 3000 samples but force has 3001",
    ),
    "jumbled": (
        lambda r: _columns(r, time=_time(3001)[::-1]),
        {},
        [],
        "time is not increasing at sample 1",
    ),
}


@pytest.mark.parametrize("case", sorted(TIMED))
def test_a_bad_time_dataset_is_refused_streamed_as_read_whole(
    stream_recording, tmp_path, capsys, case
):
    columns, attrs, extra, phrase = TIMED[case]
    path = write_h5(tmp_path / "rec.h5", columns(stream_recording), attrs=attrs)
    whole = run(capsys, ["identify", path, *BASE, *extra])
    assert whole[0] == 2 and len(whole[1]) == 1 and phrase in whole[1][0], whole[1]
    for argv in (
        ["identify", path, *BASE, *extra, "--chunk-size", "700"],
        ["batch", path, *BASE, *extra],
    ):
        code, errors, _ = run(capsys, argv)
        assert code == 2 and errors == whole[1], (argv[0], errors, whole[1])
    store = write_zarr(tmp_path / "rec.zarr", columns(stream_recording), attrs=attrs)
    code, errors, _ = run(capsys, ["identify", store, *BASE, *extra])
    assert code == 2 and errors == [e.replace(path, store) for e in whole[1]], errors


def test_zarr_takes_its_time_array_as_hdf5_read_whole(stream_recording, tmp_path, capsys):
    """A Zarr record with a time array (once ignored): its rate, start and warnings those
    of the same record in HDF5 read whole, and the same parameters."""
    columns = _columns(stream_recording, time=_time(3001, 3.0, jitter=0.05))
    h5 = write_h5(tmp_path / "rec.h5", columns, attrs={})
    store = write_zarr(tmp_path / "rec.zarr", columns, attrs={})
    (rate, start, _), whole = _streamed_and_whole(h5)
    streamed, _ = _streamed_and_whole(store)
    assert streamed[:2] == (whole.sample_rate, whole.start_time) == (rate, start)
    assert streamed[2] == tuple(w.replace(h5, store) for w in whole.warnings)
    code, _, memory = run(capsys, ["identify", h5, *BASE])
    assert code == 0
    code, errors, document = run(capsys, ["identify", store, *BASE])
    assert code == 0, errors
    for name, parameter in memory["parameters"].items():
        np.testing.assert_allclose(
            document["parameters"][name]["value"],
            parameter["value"],
            rtol=1e-6,
            atol=0.0,
            err_msg=f"{name}: Zarr streamed vs HDF5 in memory",
        )


def test_a_mapped_daq_file_with_time_streams_with_its_time_base(tmp_path, no_whole_read):
    """--channel on a DAQ file whose rate comes from its time dataset (once read whole):
    read in spans, the mapped channels in SI, the rate the time column's."""
    from forcestate.stream.mapped import record_source, streams_mapped
    from test_stream_mapped import CHANNELS, _write_daq, simulated_record

    recording = simulated_record()
    path = _write_daq(tmp_path / "daq.h5", recording, rate_attribute=False, time=True)
    options = {"channels": CHANNELS, "strict": True}
    assert streams_mapped(path, options)
    source = record_source(path, options)
    try:
        assert source.sample_rate == pytest.approx(FS, rel=1e-12)
        np.testing.assert_allclose(
            source.read("displacement", 0, 100),
            recording.displacement[:100],
            rtol=1e-12,
            atol=0.0,
            err_msg="LVDT read in SI",
        )
    finally:
        source.close()


def test_a_time_dataset_in_ms_is_read_in_its_unit(stream_recording, tmp_path):
    def ms(handle):
        handle["time"].attrs["unit"] = "ms"

    columns = _columns(stream_recording, time=_time(3001) * 1e3)
    path = write_h5(tmp_path / "rec.h5", columns, attrs={"sample_rate": FS}, extra=ms)
    streamed, whole = _streamed_and_whole(path)
    assert streamed == (whole.sample_rate, whole.start_time, whole.warnings)
    assert streamed[0] == pytest.approx(FS, rel=1e-9)
    with pytest.raises(InputError, match="gives 1 Hz but a sample rate of 1000 Hz"):
        _streamed_and_whole(write_h5(tmp_path / "unlabelled.h5", columns))
