"""Channel maps (TOML and --channel), unit conversion to SI, provenance."""

from __future__ import annotations

import functools
import hashlib

import numpy as np
import pytest

from forcestate import modulated_sine, simulate
from forcestate.errors import InputError
from forcestate.io import (
    build_channel_map,
    file_record,
    load_channel_map,
    parse_channel_option,
    read_csv,
    scale_to_si,
)
from forcestate.io.units import POUND_FORCE, STANDARD_GRAVITY
from forcestate.recording import Role


@functools.lru_cache(maxsize=1)
def known():
    exc = modulated_sine(5.0, 10.0, 20, 512.0)
    return simulate({"k1": 1000.0, "b1": 2.0}, 1.0, exc.force, exc.sample_rate)


@pytest.mark.parametrize(
    ("unit", "role", "factor"),
    [
        ("g", Role.ACCELERATION, STANDARD_GRAVITY),
        ("m/s²", Role.ACCELERATION, 1.0),
        ("mm", Role.DISPLACEMENT, 1e-3),
        ("µm", Role.DISPLACEMENT, 1e-6),
        ("um", Role.DISPLACEMENT, 1e-6),
        ("in", Role.DISPLACEMENT, 0.0254),
        ("in/s", Role.VELOCITY, 0.0254),
        ("lbf", Role.FORCE, POUND_FORCE),
        ("kN", Role.FORCE, 1e3),
        ("", Role.FORCE, 1.0),
        ("ms", "time", 1e-3),
    ],
)
def test_unit_factors(unit, role, factor):
    np.testing.assert_allclose(
        scale_to_si(unit, role), factor, rtol=1e-12, atol=0, err_msg=f"{unit} as {role}"
    )


def test_voltage_needs_sensitivity_and_converts():
    with pytest.raises(InputError, match="need a sensitivity"):
        scale_to_si("mV", Role.FORCE)
    # 2.25 mV/N: 4.5 mV is 2 N
    np.testing.assert_allclose(
        4.5 * scale_to_si("mV", Role.FORCE, sensitivity="2.25 mV/N"), 2.0, rtol=1e-12, atol=0
    )
    # 10 mV/g read in V: 0.1 V is 10 g
    np.testing.assert_allclose(
        0.1 * scale_to_si("V", Role.ACCELERATION, sensitivity=10.0, sensitivity_unit="mV/g"),
        10 * STANDARD_GRAVITY,
        rtol=1e-12,
        atol=0,
    )
    with pytest.raises(InputError, match="does not turn volts into"):
        scale_to_si("mV", Role.FORCE, sensitivity="10 mV/g")


def test_wrong_dimension_and_unknown_unit():
    with pytest.raises(InputError, match="is a length, but the channel is acceleration"):
        scale_to_si("mm", Role.ACCELERATION)
    with pytest.raises(InputError, match="unknown unit 'furlong'"):
        scale_to_si("furlong", Role.DISPLACEMENT)


def test_parse_channel_option():
    spec = parse_channel_option("force=Load cell:mV,sensitivity=2.25 mV/N,sign=-1,offset=0.5")
    assert (spec.role, spec.channel, spec.unit, spec.sensitivity) == (
        "force",
        "Load cell",
        "mV",
        "2.25 mV/N",
    )
    assert spec.sign == -1.0 and spec.offset == 0.5
    colon = parse_channel_option("acceleration=3:+Z")  # ':+Z' is not a unit: part of the name
    assert colon.channel == "3:+Z" and colon.unit is None
    unit_only = parse_channel_option("displacement=:mm")
    assert unit_only.channel is None and unit_only.unit == "mm"
    for bad in ("mass=x", "force", "force=x,gain=3", "force=x,sign=2"):
        with pytest.raises(InputError):
            parse_channel_option(bad)


def _daq_csv(path, sim):
    """A DAQ export: odd names, voltages, an inverted load cell with an offset."""
    sensitivity = 2.25e-3  # V/N
    with open(path, "w") as stream:
        stream.write("Time (s),Load cell,Accel Z,LVDT\n")
        for t, f, a, x in zip(sim.time, sim.force, sim.acceleration, sim.displacement, strict=True):
            volts = -f * sensitivity + 0.010
            stream.write(f"{t:.9f},{volts:.12e},{a / STANDARD_GRAVITY:.12e},{x * 1e3:.12e}\n")


def test_toml_channel_map_applies_units_sign_offset(tmp_path):
    sim = known()
    data = tmp_path / "daq.csv"
    _daq_csv(data, sim)
    rig = tmp_path / "rig.toml"
    rig.write_text(
        """
[time]
channel = "Time"

[force]
channel = "Load cell"
unit = "V"
sensitivity = "2.25 mV/N"
sign = -1
offset = 0.010

[acceleration]
channel = "Accel Z"
unit = "g"

[displacement]
channel = "LVDT"
unit = "mm"
"""
    )
    recording = read_csv(data, channel_map=rig)
    for role, true in (
        (Role.FORCE, sim.force),
        (Role.ACCELERATION, sim.acceleration),
        (Role.DISPLACEMENT, sim.displacement),
    ):
        scale = np.max(np.abs(true))
        np.testing.assert_allclose(
            recording.get(role), true, rtol=0, atol=1e-9 * scale, err_msg=role.value
        )
    force = recording.channels[Role.FORCE]
    assert force.name == "Load cell" and force.unit == "V"
    np.testing.assert_allclose(force.scale, -1 / 2.25e-3, rtol=1e-12, atol=0, err_msg="scale")
    # the same from the command-line syntax, overriding the file's displacement unit
    same = read_csv(
        data,
        channels=[
            "time=Time",
            "force=Load cell:V,sensitivity=2.25 mV/N,sign=-1,offset=0.010",
            "acceleration=Accel Z:g",
            "displacement=LVDT:mm",
        ],
    )
    np.testing.assert_allclose(same.force, recording.force, rtol=0, atol=1e-12, err_msg="cli")


def test_bad_channel_maps(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[force]\nchanel = 'x'\n")
    with pytest.raises(InputError, match="unknown key"):
        load_channel_map(bad)
    bad.write_text("[force\n")
    with pytest.raises(InputError, match="not valid TOML"):
        load_channel_map(bad)
    with pytest.raises(InputError, match="channel map not found"):
        load_channel_map(tmp_path / "none.toml")


def test_missing_mapped_channel_lists_the_available_ones(tmp_path):
    data = tmp_path / "daq.csv"
    _daq_csv(data, known())
    with pytest.raises(InputError, match="no channel 'Load' for force; the file has 'Time"):
        read_csv(data, channels=["force=Load"])


def test_file_record_sha256(tmp_path):
    path = tmp_path / "x.bin"
    path.write_bytes(b"forcestate")
    record = file_record(path, "data")
    assert record == {
        "path": str(path),
        "sha256": hashlib.sha256(b"forcestate").hexdigest(),
        "bytes": 10,
        "role": "data",
    }


@pytest.mark.parametrize(
    ("unit", "role", "factor"),
    [
        ("MN", Role.FORCE, 1e6),  # mega: it used to be lower-cased to mN (1e9 off)
        ("Mn", Role.FORCE, 1e6),  # its M is a prefix: mega, whatever the case of the n
        ("mn", Role.FORCE, 1e-3),
        ("KN", Role.FORCE, 1e3),  # K is no SI prefix: the harmless upper case of kN
        ("kn", Role.FORCE, 1e3),
        ("CM", Role.DISPLACEMENT, 1e-2),
        ("mM", Role.DISPLACEMENT, 1e-3),
        ("UM", Role.DISPLACEMENT, 1e-6),
        ("M/S", Role.VELOCITY, 1.0),
        ("M/S2", Role.ACCELERATION, 1.0),
        ("G", Role.ACCELERATION, STANDARD_GRAVITY),  # a lone G is no prefix
        ("LBF", Role.FORCE, POUND_FORCE),
        ("MIN", "time", 60.0),  # 'in' takes no SI prefix: MIN is the minute
        ("S", "time", 1.0),
    ],
)
def test_unit_case_never_changes_a_prefix(unit, role, factor):
    np.testing.assert_allclose(
        scale_to_si(unit, role), factor, rtol=1e-12, atol=0, err_msg=f"{unit} as {role}"
    )


@pytest.mark.parametrize(
    ("unit", "role", "readings"),
    [
        ("MM", Role.DISPLACEMENT, "'Mm' (mega-m) or 'mm' (milli-m)"),
        ("Mm", Role.DISPLACEMENT, "'Mm' (mega-m) or 'mm' (milli-m)"),
        ("MM/S", Role.VELOCITY, "'Mm/s' (mega-m/s) or 'mm/s' (milli-m/s)"),
        ("MG", Role.ACCELERATION, "'Mg' (mega-g) or 'mg' (milli-g)"),
        ("GN", Role.ACCELERATION, "'GN' (giga-N) or 'gn' (acceleration)"),
        ("MS", "time", "'Ms' (mega-s) or 'ms' (milli-s)"),
    ],
)
def test_a_case_with_two_readings_is_refused_naming_both(unit, role, readings):
    """'MM' was read as mm, 'MV' as mV: lower-cased before the lookup, an SI prefix's
    upper case (mega, giga) silently became another prefix."""
    with pytest.raises(InputError) as error:
        scale_to_si(unit, role, channel="LVDT")
    assert str(error.value) == (
        f"channel 'LVDT': unit '{unit}' is ambiguous: {readings}; write it in its exact case"
    )


def test_a_voltage_in_mega_case_is_refused_not_read_as_millivolts():
    with pytest.raises(InputError, match=r"'MV' \(mega-V\) or 'mV' \(milli-V\)"):
        scale_to_si("MV", Role.FORCE, sensitivity="2.25 mV/N")
    np.testing.assert_allclose(
        scale_to_si("mv", Role.FORCE, sensitivity="2.25 mv/N"),
        1 / 2.25,
        rtol=1e-12,
        atol=0,
        err_msg="mv is mV",
    )


def test_force_in_meganewton_read_from_a_csv_header(tmp_path):
    sim = known()
    path = tmp_path / "mn.csv"
    rows = ["time,force [MN],displacement [mm]"]
    for t, f, x in zip(sim.time, sim.force, sim.displacement, strict=True):
        rows.append(f"{float(t)!r},{float(f / 1e6)!r},{float(x * 1e3)!r}")
    path.write_text("\n".join(rows) + "\n")
    recording = read_csv(path)
    np.testing.assert_allclose(
        recording.force, sim.force, rtol=1e-12, atol=0, err_msg="force from MN"
    )
    assert recording.channels[Role.FORCE].to_dict()["scale_to_si"] == 1e6
    path.write_text(path.read_text().replace("[mm]", "[MM]"))
    with pytest.raises(InputError) as error:
        read_csv(path)
    assert str(error.value) == (
        f"{path}: channel 'displacement': unit 'MM' is ambiguous: 'Mm' (mega-m) or "
        "'mm' (milli-m); write it in its exact case"
    )


def test_an_ambiguous_unit_after_the_colon_is_a_unit_not_part_of_the_name():
    spec = parse_channel_option("displacement=LVDT:MM")
    assert (spec.channel, spec.unit) == ("LVDT", "MM")


def test_a_role_given_twice_on_the_command_line_is_refused(tmp_path):
    """The last one used to win silently (N vs kN), or a second entry with no name
    dropped the first one's name (then: missing column 'force')."""
    for twice in (
        ["force=Load:N", "force=Load:kN"],
        ["force=Load:kN", "force=,sign=-1"],
        ["force=Load", "displacement=LVDT:mm", "force=Load"],
    ):
        with pytest.raises(InputError) as error:
            build_channel_map(None, twice)
        assert str(error.value) == "--channel force given twice; give each role once", twice
    rig = tmp_path / "rig.toml"
    rig.write_text('[force]\nchannel = "Load cell"\nunit = "kN"\n')
    merged = build_channel_map(rig, ["force=:N", "displacement=LVDT:mm"])
    force = merged.get("force")  # the map's entry, overridden field by field
    assert (force.channel, force.unit) == ("Load cell", "N")
    assert merged.get("displacement").unit == "mm"


def test_cli_refuses_a_repeated_channel_in_one_line(tmp_path, capsys):
    from forcestate.cli import main

    data = tmp_path / "daq.csv"
    _daq_csv(data, known())
    args = ["identify", str(data), "--mass", "1", "--terms", "k1", "--quiet"]
    repeated = ["--channel", "force=Load cell:V", "--channel", "force=Load cell:mV"]
    capsys.readouterr()
    assert main([*args, *repeated]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["forcestate: error: --channel force given twice; give each role once"], err
