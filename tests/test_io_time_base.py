"""Every rate a file states must agree with its time base (:func:`forcestate.io.raw.time_base`):
a time column and a rate attribute or waveform increment that contradict it are refused,
as a contradicting --sample-rate is; a channel's own rate is compared with the file's the
others inherit; a non-positive rate names its channel; an unlabelled time column whose
rate is implausibly low (in ms?) is a warning."""

from __future__ import annotations

import numpy as np
import pytest

from forcestate.errors import InputError
from forcestate.io import read_recording
from forcestate.io.raw import RawChannel, RawTable, finish
from test_io_formats import known

FS = 512.0


def _table(*extra, rates=(None, None), file_rate=None, time=None, time_unit=""):
    sim = known()
    channels = [
        RawChannel("force", sim.force, "N", rates[0]),
        RawChannel("displacement", sim.displacement, "m", rates[1]),
        *extra,
    ]
    if time is not None:
        channels.append(RawChannel("time", time, time_unit))
    return RawTable(tuple(channels), "mem.dat", sample_rate=file_rate)


def _seconds(rate=FS) -> np.ndarray:
    return np.arange(known().force.size) / rate


def _refusal(table, **options) -> str:
    with pytest.raises(InputError) as refusal:
        finish(table, **options)
    return str(refusal.value)


@pytest.mark.parametrize(
    ("table", "by"),
    [
        (_table(file_rate=2 * FS, time=_seconds()), "by the file"),
        (_table(rates=(2 * FS, None), time=_seconds()), "by channel 'force'"),
        (_table(rates=(2 * FS, 2 * FS), time=_seconds()), "by channel 'force'"),
    ],
    ids=["file rate", "one channel", "every channel"],
)
def test_a_rate_contradicting_the_time_column_is_refused(table, by):
    assert _refusal(table) == (
        f"mem.dat: the time column 'time' gives 512 Hz but a sample rate of 1024 Hz was stated {by}"
    )


def test_rates_agreeing_with_the_time_column_are_accepted():
    table = _table(rates=(FS * (1 + 1e-4), None), file_rate=FS, time=_seconds())
    recording = finish(table)
    assert recording.sample_rate == pytest.approx(FS, rel=1e-12)
    assert recording.warnings == ()


def test_a_channel_rate_is_compared_with_the_file_rate_the_others_inherit():
    assert _refusal(_table(rates=(2 * FS, None), file_rate=FS)) == (
        "mem.dat: channels have different sample rates: 'force' 1024 Hz, "
        "'displacement' 512 Hz (the file's)"
    )
    assert finish(_table(rates=(FS, None), file_rate=FS)).sample_rate == FS
    # every channel has its own rate: the file's applies to none of them
    assert finish(_table(rates=(FS, FS), file_rate=2 * FS)).sample_rate == FS


@pytest.mark.parametrize("rate", [-FS, float("nan"), 0.0])
def test_a_non_positive_channel_rate_names_its_channel(rate):
    """A negative waveform increment once read 'channels have different sample rates:
    -512 Hz, -512 Hz'."""
    message = _refusal(_table(rates=(rate, rate)))
    assert message == (
        f"mem.dat: channel 'force': states a sample rate of {rate:.6g} Hz; "
        "it must be finite and positive"
    )


def test_an_unlabelled_time_column_in_ms_is_a_warning():
    """Item 13: time in ms without a unit reads as 0.512 Hz: a warning naming the fix;
    none once the unit is stated, or a rate confirms it, or the rate is plausible."""
    ms = _seconds() * 1e3
    recording = finish(_table(time=ms))
    assert recording.sample_rate == pytest.approx(FS / 1e3, rel=1e-9)
    assert recording.warnings == (
        "mem.dat: the time column 'time' states no unit and gives 0.512 Hz; if it is not "
        "in seconds, state its unit (e.g. --channel time=time:ms)",
    )
    assert finish(_table(time=ms), channels=["time=time:ms"]).warnings == ()
    assert finish(_table(time=ms, time_unit="ms")).warnings == ()
    assert finish(_table(time=ms), sample_rate=FS / 1e3).warnings == ()
    assert finish(_table(time=_seconds())).warnings == ()


def test_npz_rate_and_time_must_agree(tmp_path):
    sim = known()
    arrays = {"force": sim.force, "displacement": sim.displacement, "time": _seconds()}
    np.savez(tmp_path / "agree.npz", **arrays, sample_rate=FS)
    assert read_recording(tmp_path / "agree.npz").sample_rate == pytest.approx(FS, rel=1e-12)
    np.savez(tmp_path / "disagree.npz", **arrays, sample_rate=2 * FS)
    with pytest.raises(InputError, match="gives 512 Hz but a sample rate of 1024 Hz was stated by"):
        read_recording(tmp_path / "disagree.npz")


def test_tdms_increment_and_time_must_agree(tmp_path):
    nptdms = pytest.importorskip("nptdms")
    sim = known()

    def write(path, increment, time=True):
        properties = {"wf_increment": increment}
        objects = [nptdms.RootObject({}), nptdms.GroupObject("Data")]
        if time:
            objects.append(nptdms.ChannelObject("Data", "time", _seconds()))
        for name in ("force", "displacement"):
            objects.append(nptdms.ChannelObject("Data", name, getattr(sim, name), properties))
        with nptdms.TdmsWriter(str(path)) as writer:
            writer.write_segment(objects)
        return path

    recording = read_recording(write(tmp_path / "agree.tdms", 1.0 / FS))
    assert recording.sample_rate == pytest.approx(FS, rel=1e-12)
    with pytest.raises(InputError) as refusal:
        read_recording(write(tmp_path / "disagree.tdms", 0.5 / FS))
    assert str(refusal.value).endswith(
        "the time column 'Data/time' gives 512 Hz but a sample rate of 1024 Hz was stated "
        "by channel 'Data/force'"
    )
    with pytest.raises(InputError, match="channel 'Data/force': states a sample rate of -512"):
        read_recording(write(tmp_path / "negative.tdms", -1.0 / FS, time=False))
