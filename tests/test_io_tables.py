"""Each reader's raw table against the arrays written with the format's own library.

Exact: the numbers a file holds come back bit for bit (CSV through repr, which round
trips a float), with the names, units and rates the file states, and every malformed
file is one InputError naming the problem.
"""

from __future__ import annotations

import re

import h5py
import numpy as np
import pytest
import scipy.io

from forcestate.errors import InputError
from forcestate.io import read_recording
from forcestate.io.hdf5 import hdf5_table, text_of
from forcestate.io.matlab import mat_table
from forcestate.io.readers import EXTENSIONS, FORMATS
from forcestate.io.tabular import csv_table, npz_table, split_header

RNG = np.random.default_rng(7)
FORCE = RNG.normal(0, 10, 50)
DISPLACEMENT = RNG.normal(0, 1e-3, 50)


def _by_name(table):
    return {ch.name: ch for ch in table.channels}


@pytest.mark.parametrize(
    ("cell", "expected"),
    [
        ("displacement [mm]", ("displacement", "mm")),
        ("acceleration (g)", ("acceleration", "g")),
        ("  force  ", ("force", "")),
        ("force [ kN ]", ("force", "kN")),
        ("x []", ("x", "")),
    ],
)
def test_split_header(cell, expected):
    assert split_header(cell) == expected


@pytest.mark.parametrize("delimiter", [",", ";", "\t"])
def test_csv_columns_round_trip(tmp_path, delimiter):
    path = tmp_path / "rec.csv"
    lines = ["# a comment", delimiter.join(["force [kN]", "displacement (mm)", "time"])]
    lines += [
        delimiter.join([repr(float(f)), repr(float(x)), repr(i / 100)])
        for i, (f, x) in enumerate(zip(FORCE, DISPLACEMENT, strict=True))
    ]
    path.write_text("\ufeff" + "\n".join([*lines[:3], "", "  # indented comment", *lines[3:]]))
    table = csv_table(path)
    assert table.names() == ["force", "displacement", "time"] and table.source == str(path)
    channels = _by_name(table)
    np.testing.assert_array_equal(channels["force"].values, FORCE)
    np.testing.assert_array_equal(channels["displacement"].values, DISPLACEMENT)
    assert (channels["force"].unit, channels["displacement"].unit) == ("kN", "mm")
    assert channels["time"].unit == ""


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "the file is empty"),
        ("# only a comment\n", "the file is empty"),
        ("force,displacement\n", "the file has a header but no data rows"),
        ("force,,x\n1,2,3\n", "the header has an empty column name"),
        ("force,x\n1,2\n3\n", "row 3 has 1 cells, the header has 2"),
        ("force,x\n1,2\n3,abc\n", "channel 'x': non-numeric cell 'abc' in row 3"),
        # Python's float() reads digit separators ('1_0' is 10): not a number in a CSV
        ("force,x\n1,2\n3,1_0\n", "channel 'x': non-numeric cell '1_0' in row 3"),
    ],
)
def test_malformed_csv(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(InputError) as error:
        csv_table(path)
    assert str(error.value) == f"{path}: {message}"


def test_binary_and_undecodable_csv(tmp_path):
    path = tmp_path / "bin.csv"
    path.write_bytes(b"force\x00,x\n1,2\n")
    with pytest.raises(InputError) as error:
        csv_table(path)
    assert str(error.value) == f"{path}: is a binary file, not CSV text"
    path.write_bytes(b"force,x\n\xff\xfe1,2\n")
    with pytest.raises(InputError, match="cannot read file as UTF-8 text"):
        csv_table(path)
    single = tmp_path / "single.csv"
    single.write_text("force\n1\n2\n")
    assert csv_table(single).names() == ["force"]


def test_npz_arrays_units_and_rate(tmp_path):
    path = tmp_path / "rec.npz"
    np.savez(
        path,
        force=FORCE,
        Displacement=DISPLACEMENT[:, None],  # a column vector is a channel too
        displacement_unit=np.array("mm"),
        FS=np.array(256.0),
        counts=np.arange(50, dtype=np.int16),
    )
    table = npz_table(path)
    assert table.sample_rate == 256.0
    channels = _by_name(table)
    assert set(channels) == {"force", "Displacement", "counts"}
    np.testing.assert_array_equal(channels["force"].values, FORCE)
    np.testing.assert_array_equal(channels["Displacement"].values, DISPLACEMENT)
    assert channels["Displacement"].unit == "mm" and channels["force"].unit == ""
    assert channels["counts"].values.dtype == float
    np.savez(path, force=FORCE, sampling_rate=np.array(100), force_unit=np.array(["kN"]))
    table = npz_table(path)
    assert table.sample_rate == 100.0 and _by_name(table)["force"].unit == "kN"
    np.savez(path, force=FORCE, force_unit=np.array([], dtype="U1"))
    assert _by_name(npz_table(path))["force"].unit == ""
    assert npz_table(path).sample_rate is None


@pytest.mark.parametrize(
    "unit",
    [np.bytes_(b"kN"), np.array(b"kN"), np.array([b"kN"]), np.array("kN"), np.array(["kN"])],
    ids=["np.bytes_", "0-d S", "1-element S", "0-d U", "1-element U"],
)
def test_npz_unit_text_in_bytes_or_str(tmp_path, unit):
    """A bytes unit used to be str(np.bytes_): "unknown unit 'b'kN''"."""
    path = tmp_path / "rec.npz"
    np.savez(path, force=FORCE, force_unit=unit)
    assert _by_name(npz_table(path))["force"].unit == "kN"


def test_npz_non_numeric_arrays_are_kept_unread_not_refused(tmp_path):
    """A note or label array is listed as it is stored (the HDF5 and TDMS readers skip
    what is not picked); it used to refuse the whole record."""
    path = tmp_path / "rec.npz"
    note = np.array(["hello"])
    np.savez(path, force=FORCE, note=note, when=np.arange(3).astype("datetime64[s]"))
    channels = _by_name(npz_table(path))
    assert set(channels) == {"force", "note", "when"}
    np.testing.assert_array_equal(channels["note"].values, note)
    assert channels["when"].values.dtype.kind == "M"


@pytest.mark.parametrize(
    ("arrays", "match"),
    [
        ({"force": FORCE, "sample_rate": np.array([1.0, 2.0])}, "'sample_rate' must be a single"),
        ({"force": FORCE, "fs": np.array("fast")}, "'fs' must be a single number"),
        ({"force": FORCE, "fs": np.array(np.nan)}, "sample_rate is NaN"),
        ({"force": np.ones((3, 4))}, r"must be one-dimensional, got shape \(3, 4\)"),
    ],
)
def test_malformed_npz(tmp_path, arrays, match):
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    with pytest.raises(InputError, match=match):
        npz_table(path)


def test_a_single_npy_array_is_not_an_npz(tmp_path):
    npy = tmp_path / "one.npz"
    with open(npy, "wb") as stream:
        np.save(stream, FORCE)
    with pytest.raises(InputError, match=r"not an \.npz archive"):
        npz_table(npy)


def test_not_an_npz(tmp_path):
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(InputError) as error:
        npz_table(junk)
    assert re.fullmatch(
        rf"{re.escape(str(junk))}: not a readable \.npz file \(\w+\)", str(error.value)
    )


def test_hdf5_datasets_units_and_rates(tmp_path):
    path = tmp_path / "rec.h5"
    with h5py.File(path, "w") as handle:
        handle.attrs["dt"] = 1 / 200.0
        rig = handle.create_group("rig")
        rig.attrs["sample_rate"] = 400.0
        force = rig.create_dataset("force", data=FORCE)
        force.attrs["units"] = np.bytes_(b"kN")
        handle.create_dataset("displacement", data=DISPLACEMENT[:, None]).attrs["unit"] = "mm"
        handle.create_dataset("image", data=np.ones((4, 5)))
        handle.create_dataset("label", data="text")
        handle.create_dataset("fs", data=123.0)
    table = hdf5_table(path)
    assert table.sample_rate == 200.0  # the file's own attribute comes before scalars
    channels = _by_name(table)
    assert set(channels) == {"rig/force", "displacement"}
    np.testing.assert_array_equal(channels["rig/force"].values, FORCE)
    np.testing.assert_array_equal(channels["displacement"].values, DISPLACEMENT)
    assert channels["rig/force"].unit == "kN" and channels["displacement"].unit == "mm"
    assert channels["rig/force"].sample_rate == 400.0  # from its group
    assert channels["displacement"].sample_rate is None
    with h5py.File(path, "a") as handle:
        del handle.attrs["dt"]
    assert hdf5_table(path).sample_rate == 123.0  # a scalar dataset named fs


def test_hdf5_one_element_datasets_are_channels_unless_rates(tmp_path):
    """A 1-sample record said "no 1-D numeric datasets in the file": every one-element
    array was taken for a scalar; only 0-d arrays and rate names are."""
    path = tmp_path / "one.h5"
    with h5py.File(path, "w") as handle:
        for name in ("force", "displacement"):
            handle.create_dataset(name, data=[1.5])
        handle.create_dataset("fs", data=[200.0])  # a rate in a one-element array
        handle.create_dataset("gain", data=2.0)  # 0-d: a scalar, no channel
    table = hdf5_table(path)
    assert table.names() == ["displacement", "force"] and table.sample_rate == 200.0
    np.testing.assert_array_equal(_by_name(table)["force"].values, [1.5])
    with pytest.raises(InputError) as error:
        read_recording(path)
    assert str(error.value) == f"{path}: only 1 samples; at least 16 are needed"


def test_hdf5_errors_and_attribute_text(tmp_path):
    empty = tmp_path / "empty.h5"
    with h5py.File(empty, "w") as handle:
        handle.create_dataset("scalar", data=1.0)
    with pytest.raises(InputError, match="no 1-D numeric datasets in the file"):
        hdf5_table(empty)
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5")
    with pytest.raises(InputError) as error:
        hdf5_table(junk)
    assert str(error.value).startswith(f"{junk}: not a readable HDF5 file")
    assert text_of(np.array([b"mm"])) == "mm"
    assert text_of(np.array([], dtype="S1")) == ""
    assert text_of(np.bytes_(b"m/s")) == "m/s" and text_of(3) == "3"
    step = tmp_path / "step.h5"
    with h5py.File(step, "w") as handle:
        handle.attrs["dt"] = 0.0
        handle.create_dataset("force", data=FORCE)
    assert np.isnan(hdf5_table(step).sample_rate)


def test_mat_v5_structs_units_and_rate(tmp_path):
    path = tmp_path / "rec.mat"
    scipy.io.savemat(
        path,
        {
            "rig": {"force": FORCE, "Fs": 512.0, "force_unit": "kN"},
            "displacement": DISPLACEMENT[:, None],
            "image": np.ones((3, 4)),
            "note": "text",
        },
    )
    table = mat_table(path)
    assert table.sample_rate == 512.0
    channels = _by_name(table)
    assert set(channels) == {"rig.force", "displacement"}
    np.testing.assert_array_equal(channels["rig.force"].values, FORCE)
    np.testing.assert_array_equal(channels["displacement"].values, DISPLACEMENT)
    assert channels["rig.force"].unit == "kN" and channels["displacement"].unit == ""
    no_rate = tmp_path / "norate.mat"
    scipy.io.savemat(no_rate, {"force": FORCE})
    assert mat_table(no_rate).sample_rate is None
    only_text = tmp_path / "text.mat"
    scipy.io.savemat(only_text, {"note": "text", "scalar": 1.0})
    with pytest.raises(InputError, match="no numeric vector variables in the file"):
        mat_table(only_text)
    junk = tmp_path / "junk.mat"
    junk.write_bytes(b"not a mat file at all" * 10)
    with pytest.raises(InputError, match="not a readable MAT file"):
        mat_table(junk)


def test_mat_v73_layout(tmp_path):
    path = tmp_path / "rec73.mat"
    with h5py.File(path, "w", userblock_size=512) as handle:
        handle.create_dataset("force", data=FORCE[None, :])
        handle.create_dataset("fs", data=np.array([[1000.0]]))
        unit = handle.create_dataset("force_unit", data=np.array([[ord(c)] for c in "kN"]))
        unit.attrs["MATLAB_class"] = np.bytes_(b"char")
        handle.create_dataset("#refs#/x", data=np.ones(5))
    for version in (b"  ", b"\x00\x02"):  # a bare text header, and MATLAB's own (v 2.0)
        with open(path, "r+b") as stream:
            stream.write(b"MATLAB 7.3 MAT-file".ljust(124, b" ") + version + b"IM")
        table = mat_table(path)
        channels = _by_name(table)
        assert set(channels) == {"force"} and table.sample_rate == 1000.0
        assert table.source == str(path)
    np.testing.assert_array_equal(channels["force"].values, FORCE)
    assert channels["force"].unit == "kN"


def test_every_extension_reaches_its_reader(tmp_path):
    expected = {
        ".csv": "csv",
        ".txt": "csv",
        ".tsv": "csv",
        ".npz": "npz",
        ".h5": "hdf5",
        ".hdf5": "hdf5",
        ".hdf": "hdf5",
        ".mat": "mat",
        ".uff": "uff",
        ".unv": "uff",
        ".uf": "uff",
        ".tdms": "tdms",
    }
    assert expected == EXTENSIONS
    assert set(FORMATS) == set(expected.values())
    for name, reader in FORMATS.items():
        assert (
            reader.__name__
            == {
                "csv": "read_csv",
                "npz": "read_npz",
                "hdf5": "read_hdf5",
                "mat": "read_mat",
                "uff": "read_uff",
                "tdms": "read_tdms",
            }[name]
        )
    path = tmp_path / "REC.CSV"
    path.write_text("force,x\n1,2\n")
    with pytest.raises(InputError, match=r"REC\.CSV: no motion channel"):  # read as CSV
        read_recording(path)
    with pytest.raises(InputError, match=r"not a readable \.npz file"):
        read_recording(path, format="npz")
    with pytest.raises(InputError, match=r"unsupported file type 'xls'; supported: \.csv, \.txt"):
        read_recording(path, format="xls")
    (tmp_path / "a.xyz").write_text("")
    with pytest.raises(InputError) as error:
        read_recording(tmp_path / "a.xyz")
    assert str(error.value).startswith(f"{tmp_path / 'a.xyz'}: unsupported file type '.xyz'")
    with pytest.raises(InputError) as error:
        read_recording(tmp_path / "missing.csv")
    assert str(error.value) == f"{tmp_path / 'missing.csv'}: recording not found (file not found)"


def test_uff58_table_names_units_rates_and_warnings(tmp_path):
    import pyuff

    from forcestate.io.uff import uff_table
    from test_io_formats import _uff_set

    path = tmp_path / "rec.uff"
    frf = {**_uff_set(FORCE, 512.0, 3, 1, 13, "N", "FRF"), "func_type": 4}
    sets = [
        _uff_set(FORCE, 512.0, 1, 3, 13, "kN", "Load"),
        _uff_set(DISPLACEMENT, 512.0, 2, -2, 8, "", "Disp"),
        frf,
    ]
    pyuff.UFF(str(path)).write_sets(sets, mode="overwrite")
    table = uff_table(path)
    channels = _by_name(table)
    assert set(channels) == {"Load", "Disp"}
    np.testing.assert_allclose(
        channels["Load"].values, FORCE, rtol=1e-5, atol=0, err_msg="E13.5 ordinates [kN]"
    )
    assert channels["Load"].unit == "kN" and channels["Load"].role_hint == "force"
    assert channels["Disp"].role_hint == "displacement" and channels["Disp"].unit == ""
    assert channels["Load"].sample_rate == 512.0 and channels["Load"].start_time == 0.0
    assert channels["Load"].description == ("UFF 58 set 0: node 1 +Z, ordinate type 13 (force)")
    assert channels["Disp"].description.startswith("UFF 58 set 1: node 2 -Y, ordinate type 8")
    assert table.warnings == (
        f"{path}: skipped 1 dataset 58 that are not time responses",
        f"{path}: channel 'Disp' has no unit label; assumed SI",
    )


def test_uff58_repeated_names_ms_abscissa_and_errors(tmp_path):
    import pyuff

    from forcestate.io.uff import uff_table
    from test_io_formats import _uff_set

    path = tmp_path / "rec.uff"
    first = _uff_set(FORCE, 512.0, 1, 3, 13, "N", "Ch")
    second = _uff_set(DISPLACEMENT, 512.0, 2, 1, 8, "m", "Ch")
    for dataset in (first, second):  # the abscissa in milliseconds
        dataset["x"] = dataset["x"] * 1e3
        dataset["abscissa_axis_units_lab"] = "ms"
    pyuff.UFF(str(path)).write_sets([first, second], mode="overwrite")
    channels = _by_name(uff_table(path))
    assert set(channels) == {"Ch@1+Z", "Ch@2+X"}
    assert channels["Ch@1+Z"].sample_rate == 512.0
    unnamed = _uff_set(FORCE, 512.0, 3, 2, 13, "NONE", "NONE")  # UFF's empty labels
    pyuff.UFF(str(path)).write_sets([unnamed], mode="overwrite")
    (channel,) = uff_table(path).channels
    assert channel.name == "3+Y" and channel.unit == ""
    complex_set = _uff_set(FORCE + 1j * FORCE, 512.0, 1, 3, 13, "N", "Load")
    pyuff.UFF(str(path)).write_sets([complex_set], mode="overwrite")
    with pytest.raises(InputError) as error:
        uff_table(path)
    assert str(error.value) == (
        f"{path}: channel 'Load': has complex ordinates; a time response must be real"
    )
    empty = tmp_path / "frf.uff"
    pyuff.UFF(str(empty)).write_sets(
        [{**_uff_set(FORCE, 512.0, 3, 1, 13, "N", "FRF"), "func_type": 4}], mode="overwrite"
    )
    with pytest.raises(InputError, match=r"no dataset 58 time responses \(function type 1\)"):
        uff_table(empty)
    junk = tmp_path / "junk.uff"
    junk.write_text("    -1\n  58\nnot a dataset\n")  # pyuff finds no set in it
    with pytest.raises(InputError, match=r"junk\.uff: no dataset 58 time responses"):
        uff_table(junk)


def test_tdms_table_channels_units_rates_and_errors(tmp_path):
    from nptdms import ChannelObject, GroupObject, RootObject, TdmsWriter

    from forcestate.io.tdms import tdms_table

    path = tmp_path / "rec.tdms"
    stamps = np.datetime64("2024-01-01T00:00:00") + (np.arange(50) * 2).astype("timedelta64[ms]")
    with TdmsWriter(str(path)) as writer:
        writer.write_segment(
            [
                RootObject({}),
                GroupObject("Rig"),
                ChannelObject(
                    "Rig",
                    "Load",
                    FORCE,
                    {"wf_increment": 0.002, "unit_string": "kN", "wf_start_offset": 0.5},
                ),
                ChannelObject("Rig", "LVDT", DISPLACEMENT, {"NI_UnitDescription": "mm"}),
                ChannelObject("Rig", "time", stamps, {}),
            ]
        )
    channels = _by_name(tdms_table(path))
    assert set(channels) == {"Rig/Load", "Rig/LVDT", "Rig/time"}
    np.testing.assert_array_equal(channels["Rig/Load"].values, FORCE)
    assert channels["Rig/Load"].unit == "kN" and channels["Rig/LVDT"].unit == "mm"
    np.testing.assert_allclose(
        channels["Rig/Load"].sample_rate, 500.0, rtol=1e-12, atol=0, err_msg="1 / wf_increment [Hz]"
    )
    assert channels["Rig/Load"].start_time == 0.5 and channels["Rig/LVDT"].sample_rate is None
    np.testing.assert_allclose(
        channels["Rig/time"].values,
        np.arange(50) * 0.002,
        rtol=0,
        atol=1e-12,
        err_msg="timestamps as seconds from the first",
    )
    empty = tmp_path / "empty.tdms"
    with TdmsWriter(str(empty)) as writer:
        writer.write_segment([RootObject({})])
    with pytest.raises(InputError, match="no channels in the file"):
        tdms_table(empty)
    junk = tmp_path / "junk.tdms"
    junk.write_bytes(b"not a tdms file at all")  # npTDMS reads no segment from it
    with pytest.raises(InputError, match=r"junk\.tdms: no channels in the file"):
        tdms_table(junk)
    truncated = tmp_path / "truncated.tdms"  # npTDMS drops the incomplete segment
    truncated.write_bytes(path.read_bytes()[:40])
    with pytest.raises(InputError, match=r"truncated\.tdms: no channels in the file"):
        tdms_table(truncated)


def test_fast_csv_path_takes_plain_files_and_a_single_row(tmp_path):
    from forcestate.io.tabular import _arrow_table

    path = tmp_path / "one.csv"
    path.write_text(f"force [N],x\n{float(FORCE[0])!r},{float(DISPLACEMENT[0])!r}\n")
    fast = _arrow_table(path, str(path))
    assert fast is not None, "a plain comma CSV with one data row is read by pyarrow"
    channels = _by_name(fast)
    np.testing.assert_array_equal(channels["force"].values, FORCE[:1])
    np.testing.assert_array_equal(channels["x"].values, DISPLACEMENT[:1])
    assert channels["force"].unit == "N"
    careful = _by_name(csv_table(path))  # the same table whichever path reads it
    np.testing.assert_array_equal(careful["x"].values, DISPLACEMENT[:1])


def test_malformed_csv_and_npz_messages_name_file_and_channel(tmp_path):
    path = tmp_path / "big.csv"
    path.write_text('force,x\n1,"' + "a" * 200_000 + '"\n')  # beyond csv's field limit
    with pytest.raises(InputError) as error:
        csv_table(path)
    assert str(error.value) == f"{path}: malformed CSV: field larger than field limit (131072)"
    npz = tmp_path / "bad.npz"
    np.savez(npz, force=np.ones((3, 4)))
    with pytest.raises(InputError) as error:
        npz_table(npz)
    assert str(error.value) == (
        f"{npz}: channel 'force': must be one-dimensional, got shape (3, 4)"
    )


def test_hdf5_attribute_messages_units_and_writer(tmp_path):
    from forcestate.io.hdf5 import number_attribute, streaming_layout_bytes

    assert text_of(np.array([b"mm", b"m"])) == "mm"  # the first of several
    bad = tmp_path / "bad_rate.h5"
    with h5py.File(bad, "w") as handle:
        handle.attrs["sample_rate"] = "fast"
        handle.create_dataset("force", data=FORCE)
    with pytest.raises(InputError) as error:
        hdf5_table(bad)
    assert str(error.value) == (
        f"{bad}: attribute 'sample_rate' of '/' must be one number [Hz or s], got 'fast'"
    )
    with pytest.raises(InputError) as error:
        number_attribute({"fs": np.array([1.0, 2.0])}, "fs", source="x.h5")
    assert str(error.value) == "x.h5: attribute 'fs' must be one number [Hz or s], got '1.0'"
    # the streaming layout, read back with h5py itself and with the reader
    written = tmp_path / "stream.h5"
    written.write_bytes(streaming_layout_bytes({"force": FORCE, "x": np.arange(50)}, 256.0))
    with h5py.File(written, "r") as handle:
        assert handle.attrs["sample_rate"] == 256.0 and set(handle) == {"force", "x"}
        np.testing.assert_array_equal(handle["force"][()], FORCE)
        assert handle["x"].dtype == np.float64
    table = hdf5_table(written)
    assert table.sample_rate == 256.0
    assert _by_name(table)["force"].unit == ""  # no unit attribute: no unit


def test_mat_and_tdms_unreadable_files_name_the_file(tmp_path):
    from forcestate.io.tdms import tdms_table

    junk = tmp_path / "junk.mat"
    junk.write_bytes(b"not a MAT file, just text " * 8)
    with pytest.raises(InputError) as error:
        mat_table(junk)
    assert str(error.value).startswith(f"{junk}: not a readable MAT file (ValueError: ")
    empty = tmp_path / "empty.mat"
    scipy.io.savemat(empty, {"note": "text only"})
    with pytest.raises(InputError) as error:
        mat_table(empty)
    assert str(error.value) == f"{empty}: no numeric vector variables in the file"
    tdms = tmp_path / "junk.tdms"
    tdms.write_bytes(b"TDSm" + bytes(40))
    with pytest.raises(InputError) as error:
        tdms_table(tdms)
    assert str(error.value).startswith(f"{tdms}: not a readable TDMS file (ValueError: ")
