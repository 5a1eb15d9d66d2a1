"""From raw tables to recordings: the time base, channel lookup and each reader's entry.

Raw tables are built in memory from a known simulated record (tests/test_io_formats.py's
``known``); the recordings must hold its arrays in SI and every conflict must be one
InputError naming the file and the channel.
"""

from __future__ import annotations

import sys

import h5py
import numpy as np
import pytest
import pyuff
import scipy.io

from forcestate.errors import InputError
from forcestate.io import read_hdf5, read_mat, read_uff
from forcestate.io.hdf5 import hdf5_table
from forcestate.io.raw import RawChannel, RawTable, finish
from forcestate.io.tdms import tdms_table
from test_io_formats import _uff_set, known

FS = 512.0


def _table(*extra, rate=None, source="mem.dat", **kwargs):
    sim = known()
    channels = [
        RawChannel("force", sim.force, "N", rate, **kwargs),
        RawChannel("displacement", sim.displacement, "m", rate, **kwargs),
        *extra,
    ]
    return RawTable(tuple(channels), source)


def test_time_column_in_a_stated_unit():
    sim = known()
    time = RawChannel("t", 1e3 * np.arange(sim.force.size) / FS)  # milliseconds
    recording = finish(_table(time), channels=["time=t:ms"])
    assert recording.sample_rate == pytest.approx(FS, rel=1e-9)
    np.testing.assert_array_equal(recording.force, sim.force)
    np.testing.assert_array_equal(recording.displacement, sim.displacement)
    with pytest.raises(InputError) as error:
        finish(_table(RawChannel("t", np.arange(10) / FS)), channels=["time=t"])
    assert str(error.value) == (
        f"mem.dat: channel 't': has 10 samples but force has {sim.force.size}"
    )


def test_channel_rates_agree_or_stop():
    recording = finish(_table(rate=FS, start_time=0.25))
    assert recording.sample_rate == FS
    sim = known()
    table = RawTable(
        (
            RawChannel("force", sim.force, "N", FS),
            RawChannel("displacement", sim.displacement, "m", 2 * FS),
        ),
        "mem.dat",
    )
    with pytest.raises(InputError) as error:
        finish(table)
    assert str(error.value) == (
        "mem.dat: channels have different sample rates: 'force' 512 Hz, 'displacement' 1024 Hz"
    )
    with pytest.raises(InputError) as error:
        finish(_table(rate=FS), sample_rate=1000.0)
    assert str(error.value) == (
        "mem.dat: the file's channel metadata gives 512 Hz but a sample rate of 1000 Hz was stated"
    )
    with pytest.raises(InputError) as error:
        finish(_table())
    assert str(error.value).startswith("mem.dat: no time column and no sample rate")
    assert finish(_table(), sample_rate=FS).sample_rate == FS


def test_missing_channel_lists_what_the_file_has():
    with pytest.raises(InputError) as error:
        finish(_table(), channels=["force=load"])
    assert str(error.value) == (
        "mem.dat: channel 'force': no channel 'load' for force; the file has 'force', "
        "'displacement'"
    )


def test_each_reader_passes_its_options(tmp_path):
    sim = known()
    h5 = tmp_path / "rec.h5"
    with h5py.File(h5, "w") as handle:
        handle.create_dataset("load", data=sim.force)
        handle.create_dataset("displacement", data=sim.displacement)
    recording = read_hdf5(h5, sample_rate=FS, channels=["force=load"])
    np.testing.assert_array_equal(recording.force, sim.force)
    mat = tmp_path / "rec.mat"
    scipy.io.savemat(mat, {"load": sim.force, "displacement": sim.displacement})
    recording = read_mat(mat, sample_rate=FS, channels=["force=load"])
    np.testing.assert_array_equal(recording.force, sim.force)
    assert recording.sample_rate == FS and recording.source == str(mat)
    uff = tmp_path / "rec.uff"
    pyuff.UFF(str(uff)).write_sets(
        [
            _uff_set(sim.force, FS, 1, 3, 13, "N", "Load"),
            _uff_set(sim.displacement, FS, 2, 0, 8, "m", "Disp"),
        ],
        mode="overwrite",
    )
    recording = read_uff(uff, sample_rate=FS)
    np.testing.assert_allclose(
        recording.displacement,
        sim.displacement,
        rtol=1e-5,
        atol=0,
        err_msg="E13.5 displacement [m]",
    )
    from forcestate.io.uff import uff_table

    assert uff_table(uff).channels[1].description == (
        "UFF 58 set 1: node 2 scalar, ordinate type 8 (displacement)"
    )
    with pytest.raises(InputError, match="1000 Hz was stated"):
        read_uff(uff, sample_rate=1000.0)


def test_uff_unevenly_spaced_abscissa_in_ms(tmp_path):
    from forcestate.io.uff import uff_table

    sim = known()
    path = tmp_path / "uneven.uff"
    sets = []
    for values, node, kind, name in ((sim.force, 1, 13, "Load"), (sim.displacement, 2, 8, "D")):
        dataset = _uff_set(values, FS, node, 3, kind, "N" if kind == 13 else "m", name)
        dataset["abscissa_spacing"] = 0  # the abscissa is listed, in ms
        dataset["x"] = 1e3 * np.arange(values.size) / FS
        dataset["abscissa_axis_units_lab"] = "ms"
        sets.append(dataset)
    pyuff.UFF(str(path)).write_sets(sets, mode="overwrite")
    (load, _) = uff_table(path).channels
    assert load.sample_rate == pytest.approx(FS, rel=1e-6)
    assert load.start_time == 0.0


def test_missing_optional_readers_are_input_errors(tmp_path, monkeypatch):
    path = tmp_path / "x.h5"
    path.write_bytes(b"")
    monkeypatch.setitem(sys.modules, "h5py", None)
    with pytest.raises(InputError) as error:
        hdf5_table(path)
    assert str(error.value) == f"{path}: reading HDF5 needs h5py: pip install 'forcestate[io]'"
    monkeypatch.setitem(sys.modules, "nptdms", None)
    with pytest.raises(InputError) as error:
        tdms_table(tmp_path / "x.tdms")
    assert str(error.value) == (
        f"{tmp_path / 'x.tdms'}: reading TDMS needs npTDMS: pip install 'forcestate[io]'"
    )


def test_default_time_names_and_role_hints():
    sim = known()
    time = RawChannel("t", np.arange(sim.force.size) / FS)  # found as the time column
    recording = finish(_table(time))
    assert recording.sample_rate == pytest.approx(FS, rel=1e-9)
    hinted = RawTable(
        (
            RawChannel("a", sim.force, "N", FS, role_hint="force"),
            RawChannel("b", sim.force, "N", FS, role_hint="force"),
            RawChannel("displacement", sim.displacement, "m", FS),
        ),
        "mem.dat",
    )
    with pytest.raises(InputError) as error:
        finish(hinted)
    assert str(error.value) == (
        "mem.dat: 2 channels are force (a, b); choose one with --channel force=NAME"
    )


def test_assembly_messages_offsets_and_lengths():
    sim = known()
    with pytest.raises(InputError) as error:
        finish(_table(), sample_rate=FS, channels=["displacement=force"])
    assert str(error.value) == "mem.dat: channel 'force': is mapped to both force and displacement"
    with pytest.raises(InputError) as error:
        finish(RawTable((RawChannel("displacement", sim.displacement),), "mem.dat"))
    assert str(error.value) == (
        "mem.dat: missing column 'force' (no force channel); the file has displacement; "
        "name one with --channel force=NAME"
    )
    short = RawTable(
        (
            RawChannel("force", sim.force[:100]),
            RawChannel("displacement", sim.displacement[:99]),
        ),
        "mem.dat",
    )
    with pytest.raises(InputError) as error:
        finish(short, sample_rate=FS)
    assert str(error.value) == "mem.dat: channel 'displacement': has 99 samples but 'force' has 100"
    with pytest.raises(InputError) as error:
        finish(_table(), sample_rate=FS, channels=["displacement=displacement:furlong"])
    assert str(error.value).startswith("mem.dat: channel 'displacement': ")
    with pytest.raises(InputError) as error:
        finish(_table())
    assert str(error.value) == (
        "mem.dat: no time column and no sample rate; give --sample-rate HZ "
        "(or sample_rate in the channel map)"
    )
    started = finish(_table(rate=FS, start_time=0.25))
    assert started.start_time == 0.25
    offset = finish(
        _table(), sample_rate=FS, channel_map={"displacement": {"unit": "mm", "offset": 2.0}}
    )
    np.testing.assert_allclose(
        offset.displacement,
        (sim.displacement - 2.0) * 1e-3,
        rtol=1e-12,
        atol=0,
        err_msg="(x - offset) in mm to m",
    )
    assert offset.channels["displacement"].offset == pytest.approx(2e-3, rel=1e-12)


def test_channel_lookup_by_last_path_part_and_its_ambiguity():
    sim = known()
    nested = RawTable(
        (
            RawChannel("rig/cell/load", sim.force, "N"),
            RawChannel("displacement", sim.displacement, "m"),
        ),
        "mem.dat",
    )
    recording = finish(nested, sample_rate=FS, channels=["force=load"])
    assert recording.channels["force"].name == "rig/cell/load"
    np.testing.assert_array_equal(recording.force, sim.force)
    twice = RawTable(
        (
            RawChannel("a/load", sim.force, "N"),
            RawChannel("b/load", sim.force, "N"),
            RawChannel("displacement", sim.displacement, "m"),
        ),
        "mem.dat",
    )
    with pytest.raises(InputError) as error:
        finish(twice, sample_rate=FS, channels=["force=load"])
    assert str(error.value) == (
        "mem.dat: channel 'force': 2 channels are named 'load' (a/load, b/load)"
    )


def test_scale_overflow_and_missing_motion_messages():
    sim = known()
    with pytest.raises(InputError) as error:
        finish(
            _table(),
            sample_rate=FS,
            channel_map={"force": {"unit": "V", "sensitivity": 1e-310, "sensitivity_unit": "mV/N"}},
        )
    assert str(error.value) == (
        "mem.dat: channel 'force': the scale to SI (V, sensitivity 1e-310) is inf: "
        "the sensitivity or unit over- or underflows"
    )
    table = RawTable((RawChannel("force", sim.force), RawChannel("x", sim.force)), "mem.dat")
    with pytest.raises(InputError) as error:
        finish(table, sample_rate=FS)
    assert str(error.value) == (
        "mem.dat: no motion channel (displacement, velocity or acceleration); "
        "name one with --channel ROLE=NAME"
    )


def test_kinematic_check_names_both_channels():
    sim = known()
    # minus the second difference of x: x'' of the wrong sign
    wrong_sign = -np.gradient(np.gradient(sim.displacement)) * FS**2
    with pytest.raises(InputError) as error:
        finish(_table(RawChannel("acceleration", wrong_sign, "m/s^2")), sample_rate=FS)
    assert str(error.value) == (
        "mem.dat: channels 'acceleration' (acceleration) and 'displacement' (displacement) "
        "have opposite signs (x'' should equal d^2x/dt^2); give one of them sign = -1"
    )


def test_channel_rates_differing_by_exactly_the_tolerance_agree():
    # RATE_RTOL = 1e-3: 1000 Hz and 1001 Hz differ by exactly 1e-3 of the lower
    sim = known()
    table = RawTable(
        (
            RawChannel("force", sim.force, "N", 1000.0),
            RawChannel("displacement", sim.displacement, "m", 1001.0),
        ),
        "mem.dat",
    )
    assert finish(table).sample_rate == 1000.0
    table = RawTable(
        (
            RawChannel("force", sim.force, "N", 1000.0),
            RawChannel("displacement", sim.displacement, "m", 1001.001),
        ),
        "mem.dat",
    )
    with pytest.raises(InputError, match="channels have different sample rates"):
        finish(table)


@pytest.mark.parametrize("rate", [2000.01, 512.0, 2048.0, 44100.0, 1234.56])
def test_uff_rate_recovered_from_six_digit_increment(rate):
    from forcestate.io.uff import recover_rate

    increment = float(f"{1 / rate:.5e}")  # what E13.5 keeps of 1 / rate
    assert recover_rate(increment) == rate
    # 2000 Hz is 2e-9 s off 4.99998e-4 s: four times the half digit, so not taken
    assert recover_rate(4.99998e-4) == 2000.01


def test_uff_time_axis_without_unit_label_and_unnamed_channels(tmp_path):
    from forcestate.io.uff import _channel, uff_table

    sim = known()
    path = tmp_path / "nounit.uff"
    load = _uff_set(sim.force, FS, 1, 3, 13, "N", "Load")
    load["abscissa_axis_units_lab"] = "NONE"  # no time unit: seconds
    pyuff.UFF(str(path)).write_sets([load], mode="overwrite")
    (channel,) = uff_table(path).channels
    assert channel.sample_rate == FS and channel.start_time == 0.0
    # a set with no id1 is named by node and direction; an unknown direction is none
    bare = {"data": sim.force, "abscissa_inc": 1 / FS}
    assert _channel(bare, 1, "mem.uff").name == "0"
    assert _channel({**bare, "rsp_node": 5, "rsp_dir": 9}, 1, "mem.uff").name == "5"
    assert _channel({**bare, "rsp_node": 5, "rsp_dir": -2}, 1, "mem.uff").name == "5-Y"


def test_uff_uneven_abscissa_error_names_the_channel(tmp_path):
    from forcestate.io.uff import uff_table

    sim = known()
    path = tmp_path / "jumps.uff"
    dataset = _uff_set(sim.force, FS, 1, 3, 13, "N", "Load")
    dataset["abscissa_spacing"] = 0
    time = np.arange(sim.force.size) / FS
    time[100:] += 0.5  # a gap
    dataset["x"] = time
    pyuff.UFF(str(path)).write_sets([dataset], mode="overwrite")
    with pytest.raises(InputError) as error:
        uff_table(path)
    assert str(error.value).startswith(f"{path}: channel 'Load': time is not uniformly sampled")


def test_missing_pyuff_is_an_input_error(tmp_path, monkeypatch):
    from forcestate.io.uff import uff_table

    path = tmp_path / "x.uff"
    path.write_text("")
    monkeypatch.setitem(sys.modules, "pyuff", None)
    with pytest.raises(InputError) as error:
        uff_table(path)
    assert str(error.value) == f"{path}: reading UFF needs pyuff: pip install 'forcestate[io]'"
