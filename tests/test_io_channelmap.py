"""Channel maps (TOML and --channel), unit conversion to SI, provenance."""

from __future__ import annotations

import functools
import hashlib

import numpy as np
import pytest

from forcestate import modulated_sine, simulate
from forcestate.errors import InputError
from forcestate.io import (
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
