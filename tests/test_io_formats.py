"""Round trips: write a known record with each format's own library, read it, identify it."""

from __future__ import annotations

import functools
import io

import h5py
import numpy as np
import pytest
import pyuff
import scipy.io
from nptdms import ChannelObject, GroupObject, RootObject, TdmsWriter

from forcestate import identify, modulated_sine, simulate
from forcestate.errors import InputError
from forcestate.io import (
    read_csv,
    read_hdf5,
    read_mat,
    read_npz,
    read_recording,
    read_tdms,
    read_uff,
    recover_rate,
)

TRUE = {"k1": 1000.0, "b1": 2.0, "k3": 1e7}
MASS = 1.0
G = 9.80665


@functools.lru_cache(maxsize=1)
def known():
    """A simulated record (SI) of a cubic-spring joint at fs = 512 Hz."""
    exc = modulated_sine(5.0, 10.0, 20, 512.0)
    return simulate(TRUE, MASS, exc.force, exc.sample_rate)


def assert_identifies(recording, rtol=1e-3):
    result = identify(recording, mass=MASS, terms="k1,b1,k3")
    for name, value in TRUE.items():
        np.testing.assert_allclose(
            result.parameters[name].value,
            value,
            rtol=rtol,
            atol=0.0,
            err_msg=f"{name} from {recording.source}",
        )
    return result


def test_csv_with_units_in_header(tmp_path):
    sim = known()
    path = tmp_path / "rig.csv"
    rows = ["time [ms];force (kN);acceleration [g];displacement [mm]"]
    for t, f, a, x in zip(sim.time, sim.force, sim.acceleration, sim.displacement, strict=True):
        rows.append(f"{1e3 * t:.6f};{f / 1e3:.12e};{a / G:.12e};{1e3 * x:.12e}")
    path.write_text("# exported by the DAQ\n" + "\n".join(rows) + "\n")
    recording = read_csv(path)
    np.testing.assert_allclose(recording.sample_rate, 512.0, rtol=1e-9, atol=0, err_msg="fs")
    assert recording.channels[next(iter(recording.channels))].unit == "kN"
    assert_identifies(recording)


def test_csv_plain_si_with_stated_rate(tmp_path):
    sim = known()
    path = tmp_path / "plain.csv"
    data = np.column_stack([sim.force, sim.acceleration, sim.displacement])
    np.savetxt(path, data, delimiter=",", header="force,acceleration,displacement", comments="")
    with pytest.raises(InputError, match="no time column and no sample rate"):
        read_csv(path)
    assert_identifies(read_csv(path, sample_rate=512.0))


def test_npz_with_unit_arrays(tmp_path):
    sim = known()
    path = tmp_path / "rec.npz"
    np.savez(
        path,
        force=sim.force,
        acceleration=sim.acceleration / G,
        acceleration_unit=np.array("g"),
        displacement=sim.displacement * 1e6,
        displacement_unit=np.array("um"),
        sample_rate=np.array(512.0),
    )
    assert_identifies(read_npz(path))


def test_hdf5_nested_datasets_with_attributes(tmp_path):
    sim = known()
    path = tmp_path / "rec.h5"
    with h5py.File(path, "w") as handle:
        group = handle.create_group("rig")
        group.attrs["sample_rate"] = 512.0
        group.create_dataset("load", data=sim.force / 1e3).attrs["unit"] = "kN"
        group.create_dataset("accel", data=sim.acceleration / G).attrs["units"] = b"g"
        group.create_dataset("lvdt", data=sim.displacement * 1e3).attrs["unit"] = "mm"
    channels = ["force=load", "acceleration=rig/accel", "displacement=lvdt"]
    assert_identifies(read_hdf5(path, channels=channels))


def test_mat_v5_struct_and_scalar_rate(tmp_path):
    sim = known()
    path = tmp_path / "rec.mat"
    scipy.io.savemat(
        path,
        {
            "fs": 512.0,
            "test": {
                "F": sim.force[:, None],
                "acc": sim.acceleration / G,
                "x": sim.displacement * 1e3,
            },
        },
    )
    channels = ["force=test.F", "acceleration=test.acc:g", "displacement=test.x:mm"]
    assert_identifies(read_mat(path, channels=channels))


def test_mat_v73_via_hdf5(tmp_path):
    sim = known()
    path = tmp_path / "rec73.mat"
    with h5py.File(path, "w", userblock_size=512) as handle:
        for name, values in (
            ("force", sim.force),
            ("acceleration", sim.acceleration),
            ("displacement", sim.displacement),
        ):
            dataset = handle.create_dataset(name, data=values[None, :])  # MATLAB row vector
            dataset.attrs["MATLAB_class"] = np.bytes_("double")
        rate = handle.create_dataset("sample_rate", data=np.array([[512.0]]))
        rate.attrs["MATLAB_class"] = np.bytes_("double")
    with open(path, "r+b") as stream:
        stream.write(
            b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created by forcestate tests".ljust(116)
        )
    assert_identifies(read_mat(path))


def _uff_set(values, rate, node, direction, data_type, unit, name):
    return {
        "type": 58,
        "binary": 0,
        "id1": name,
        "id2": "NONE",
        "id3": "NONE",
        "id4": "NONE",
        "id5": "NONE",
        "func_type": 1,
        "func_id": 0,
        "ver_num": 0,
        "load_case_id": 0,
        "rsp_ent_name": "NONE",
        "rsp_node": node,
        "rsp_dir": direction,
        "ref_ent_name": "NONE",
        "ref_node": 1,
        "ref_dir": 3,
        "ord_data_type": 4,
        "abscissa_spacing": 1,
        "x": np.arange(values.size) / rate,
        "data": values,
        "z_axis_value": 0.0,
        "abscissa_spec_data_type": 17,
        "abscissa_len_unit_exp": 0,
        "abscissa_force_unit_exp": 0,
        "abscissa_temp_unit_exp": 0,
        "abscissa_axis_lab": "Time",
        "abscissa_axis_units_lab": "s",
        "ordinate_spec_data_type": data_type,
        "ordinate_len_unit_exp": 0,
        "ordinate_force_unit_exp": 0,
        "ordinate_temp_unit_exp": 0,
        "ordinate_axis_lab": name,
        "ordinate_axis_units_lab": unit,
        "orddenom_spec_data_type": 0,
        "orddenom_len_unit_exp": 0,
        "orddenom_force_unit_exp": 0,
        "orddenom_temp_unit_exp": 0,
        "orddenom_axis_lab": "NONE",
        "orddenom_axis_units_lab": "NONE",
        "z_axis_spec_data_type": 0,
        "z_axis_len_unit_exp": 0,
        "z_axis_force_unit_exp": 0,
        "z_axis_temp_unit_exp": 0,
        "z_axis_axis_lab": "NONE",
        "z_axis_axis_units_lab": "NONE",
    }


def test_uff58_roles_from_data_types_and_rate_recovered(tmp_path):
    sim = known()
    path = tmp_path / "rec.uff"
    sets = [
        _uff_set(sim.force, 512.0, 1, 3, 13, "N", "Load"),
        _uff_set(sim.acceleration / G, 512.0, 2, 3, 12, "g", "Accel"),
        _uff_set(sim.displacement * 1e3, 512.0, 2, 3, 8, "mm", "Disp"),
    ]
    pyuff.UFF(str(path)).write_sets(sets, mode="overwrite")
    recording = read_uff(path)
    assert recording.sample_rate == 512.0, "1/1.95312e-03 must snap to 512 Hz"
    assert {ch.name for ch in recording.channels.values()} == {"Load", "Accel", "Disp"}
    assert_identifies(recording)


@pytest.mark.parametrize("rate", [5120.0, 25600.0, 2048.0, 51.2, 3000.0, 44100.0, 1e4 / 3])
def test_recover_rate_from_rounded_increment(rate):
    stored = float(f"{1.0 / rate:.5e}")  # what UFF's E13.5 keeps
    np.testing.assert_allclose(recover_rate(stored), rate, rtol=6e-6, atol=0, err_msg=f"{stored!r}")
    if rate == int(rate):
        assert recover_rate(stored) == rate


def test_tdms_waveform_properties(tmp_path):
    sim = known()
    path = tmp_path / "rec.tdms"
    props = {"wf_increment": 1.0 / 512.0, "wf_start_offset": 0.0}
    with TdmsWriter(str(path)) as writer:
        writer.write_segment(
            [
                RootObject({}),
                GroupObject("Rig"),
                ChannelObject("Rig", "Load", sim.force / 1e3, {**props, "unit_string": "kN"}),
                ChannelObject("Rig", "Acc", sim.acceleration / G, {**props, "unit_string": "g"}),
                ChannelObject(
                    "Rig", "LVDT", sim.displacement * 1e3, {**props, "unit_string": "mm"}
                ),
            ]
        )
    channels = ["force=Load", "acceleration=Rig/Acc", "displacement=LVDT"]
    recording = read_tdms(path, channels=channels)
    np.testing.assert_allclose(recording.sample_rate, 512.0, rtol=1e-12, atol=0, err_msg="fs")
    assert_identifies(recording)


def test_read_recording_dispatch_and_unknown_extension(tmp_path):
    path = tmp_path / "rec.xyz"
    path.write_text("x")
    with pytest.raises(InputError, match="unsupported file type"):
        read_recording(path)
    with pytest.raises(InputError, match="file not found"):
        read_recording(tmp_path / "missing.csv")


def test_csv_fast_reader_equals_numpy_loadtxt_and_the_careful_reader(tmp_path):
    """pyarrow's parse against numpy.loadtxt, and against the stdlib reader it falls back to."""
    from forcestate.io import tabular

    rng = np.random.default_rng(5)
    data = rng.standard_normal((2000, 3)) * np.array([1e-3, 1e2, 1e5])
    path = tmp_path / "fast.csv"
    np.savetxt(
        path, data, delimiter=";", header="force;acceleration (g);x", comments="", fmt="%.17g"
    )
    fast = tabular._arrow_table(path, str(path))
    assert fast is not None, "a plain numeric CSV takes the fast reader"
    reference = np.loadtxt(path, delimiter=";", skiprows=1)
    rows = tabular._rows(path, str(path))
    for j, channel in enumerate(fast.channels):
        np.testing.assert_array_equal(channel.values, reference[:, j], err_msg=channel.name)
        careful = np.array([float(row[j]) for row in rows[1:]])
        np.testing.assert_array_equal(channel.values, careful, err_msg=f"{channel.name} (csv)")
    assert [(c.name, c.unit) for c in fast.channels] == [
        ("force", ""),
        ("acceleration", "g"),
        ("x", ""),
    ]
    # a comment line after the header sends the file to the careful reader
    path.write_text(path.read_text() + "# end of test\n")
    assert tabular._arrow_table(path, str(path)) is None


def test_mat_with_a_damaged_element_tag_is_refused_in_one_line(tmp_path):
    """Three bytes overwritten inside a v5 element (found by the reader fuzz test): scipy's
    loadmat raises UnboundLocalError there; read_recording says it in one line."""
    buffer = io.BytesIO()
    rng = np.random.default_rng(0)
    scipy.io.savemat(buffer, {"time": np.arange(50.0) / 100, "force": rng.standard_normal(50)})
    data = buffer.getvalue()
    path = tmp_path / "damaged.mat"
    path.write_bytes(data[:143] + bytes.fromhex("17969a") + data[146:])
    with pytest.raises(InputError) as info:
        read_recording(path)
    message = str(info.value)
    assert str(path) in message and "\n" not in message, message
    assert "not a readable MAT file" in message, message


def test_a_damaged_tdms_is_one_line_without_nptdms_log_lines(tmp_path, caplog):
    """npTDMS logged (and its console handler printed) "[nptdms.reader WARNING] ..."
    lines before the error; they are silenced during the read, and only then."""
    import logging

    path = tmp_path / "damaged.tdms"
    path.write_bytes(b"TDSm" + bytes(range(200)))  # a lead-in, then nonsense
    reader = logging.getLogger("nptdms.reader")
    filters = list(reader.filters)
    with caplog.at_level(logging.DEBUG):
        with pytest.raises(InputError) as error:
            read_tdms(path)
        assert str(error.value) == f"{path}: no channels in the file"
        assert [r for r in caplog.records if r.name.startswith("nptdms")] == []
        assert reader.filters == filters  # the silence ends with the read
        reader.warning("after the read")
    assert [r.getMessage() for r in caplog.records] == ["after the read"]
