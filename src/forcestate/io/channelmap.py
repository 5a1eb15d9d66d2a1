"""Channel maps: which channel of a file is force, acceleration, displacement, velocity.

A rig's map is written once, in TOML::

    # rig.toml
    sample_rate = 5120.0          # [Hz], only when the file has no time base

    [time]
    channel = "Time"
    unit = "ms"

    [force]
    channel = "Load cell"
    unit = "mV"
    sensitivity = "2.25 mV/N"
    sign = -1                     # the load cell pulls positive
    offset = 0.0                  # in file units, subtracted before scaling

    [acceleration]
    channel = "Accel Z"
    unit = "g"

    [displacement]
    channel = "LVDT"
    unit = "mm"

The same on the command line: ``--channel force=Load cell:mV,sensitivity=2.25 mV/N,sign=-1``
(``ROLE=NAME[:UNIT][,KEY=VALUE...]``; an empty NAME keeps the default name).
Command-line entries override the file's, field by field; a role given twice on the
command line is refused (as TOML refuses a table declared twice).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

from forcestate.errors import InputError
from forcestate.io.units import is_known_unit
from forcestate.recording import Role, check_sample_rate

MAP_ROLES = ("time", *(role.value for role in Role))
SPEC_KEYS = ("channel", "unit", "sensitivity", "sensitivity_unit", "sign", "offset")


@dataclass(frozen=True)
class ChannelSpec:
    """How to read one role from a file.

    Attributes
    ----------
    role : str
        ``time``, ``force``, ``displacement``, ``velocity`` or ``acceleration``.
    channel : str or None
        Name of the channel in the file (None: the role's own name, or the format's hint).
    unit : str or None
        Unit of the file's values (None: the file's own unit label, else SI).
    sensitivity : float or str or None
        Transducer sensitivity for voltage channels (``"10.2 mV/g"``).
    sensitivity_unit : str or None
        Unit of a bare-number sensitivity (``"mV/g"``).
    sign : float
        +1 or -1, multiplies the values.
    offset : float
        Zero reading in file units, subtracted before scaling.
    """

    role: str
    channel: str | None = None
    unit: str | None = None
    sensitivity: float | str | None = None
    sensitivity_unit: str | None = None
    sign: float = 1.0
    offset: float = 0.0
    given: frozenset = field(default=frozenset(), compare=False, repr=False)

    def merged(self, other: ChannelSpec) -> ChannelSpec:
        """This spec with every field ``other`` sets explicitly taking precedence."""
        if other.given:  # parsed from a map or --channel: exactly the keys written
            changes = {key: getattr(other, key) for key in other.given}
            return replace(self, **changes, given=self.given | other.given)
        changes = {
            key: getattr(other, key)
            for key in ("channel", "unit", "sensitivity", "sensitivity_unit")
            if getattr(other, key) is not None
        }
        if other.sign != 1.0:
            changes["sign"] = other.sign
        if other.offset != 0.0:
            changes["offset"] = other.offset
        return replace(self, **changes)

    def to_dict(self) -> dict:
        return {key: getattr(self, key) for key in ("role", *SPEC_KEYS)}


@dataclass(frozen=True)
class ChannelMap:
    """Roles to channel specs, with an optional stated sample rate [Hz].

    Attributes
    ----------
    specs : dict of str to ChannelSpec
        By role name.
    sample_rate : float or None
        fs [Hz] for files without a time base.
    source : str
        Where the map came from.
    """

    specs: dict[str, ChannelSpec] = field(default_factory=dict)
    sample_rate: float | None = None
    source: str = "<options>"

    def get(self, role: str) -> ChannelSpec | None:
        return self.specs.get(str(getattr(role, "value", role)))

    def merged(self, other: ChannelMap) -> ChannelMap:
        specs = dict(self.specs)
        for role, spec in other.specs.items():
            specs[role] = specs[role].merged(spec) if role in specs else spec
        rate = other.sample_rate if other.sample_rate is not None else self.sample_rate
        return ChannelMap(specs, rate, f"{self.source} + {other.source}")

    def to_dict(self) -> dict:
        return {
            "source": self.source,
            "sample_rate": None
            if self.sample_rate is None
            else {"value": self.sample_rate, "unit": "Hz"},
            "channels": {role: spec.to_dict() for role, spec in self.specs.items()},
        }


def _sign(value, source, role) -> float:
    try:
        sign = float(value)
    except (TypeError, ValueError):
        raise InputError(f"sign '{value}' must be +1 or -1", source=source, channel=role) from None
    if sign not in (1.0, -1.0):
        raise InputError(f"sign must be +1 or -1, got {value}", source=source, channel=role)
    return sign


def _offset(value, source, role) -> float:
    try:
        offset = float(value)
    except (TypeError, ValueError):
        raise InputError(f"offset '{value}' is not a number", source=source, channel=role) from None
    if offset != offset or abs(offset) == float("inf"):
        raise InputError("offset must be finite", source=source, channel=role)
    return offset


def spec_from_dict(role: str, entry, *, source: str) -> ChannelSpec:
    """A :class:`ChannelSpec` from a TOML table (or a bare channel name)."""
    if role not in MAP_ROLES:
        raise InputError(
            f"unknown role '{role}'; choose from {', '.join(MAP_ROLES)}", source=source
        )
    if isinstance(entry, str):
        entry = {"channel": entry}
    if not isinstance(entry, dict):
        raise InputError("must be a table or a channel name", source=source, channel=role)
    unknown = sorted(set(entry) - set(SPEC_KEYS))
    if unknown:
        raise InputError(
            f"unknown key(s) {', '.join(unknown)}; allowed: {', '.join(SPEC_KEYS)}",
            source=source,
            channel=role,
        )
    for key in ("channel", "unit", "sensitivity_unit"):
        if key in entry and not isinstance(entry[key], str):
            raise InputError(f"'{key}' must be a string", source=source, channel=role)
    sensitivity = entry.get("sensitivity")
    if sensitivity is not None and not isinstance(sensitivity, (int, float, str)):
        raise InputError("'sensitivity' must be a number or a string", source=source, channel=role)
    return ChannelSpec(
        role=role,
        channel=entry.get("channel") or None,
        unit=entry.get("unit"),
        sensitivity=sensitivity,
        sensitivity_unit=entry.get("sensitivity_unit"),
        sign=_sign(entry.get("sign", 1.0), source, role),
        offset=_offset(entry.get("offset", 0.0), source, role),
        given=frozenset(key for key in SPEC_KEYS if entry.get(key) not in (None, "")),
    )


def map_from_dict(data: dict, *, source: str = "<dict>") -> ChannelMap:
    """A :class:`ChannelMap` from a parsed TOML document (see module docstring)."""
    if not isinstance(data, dict):
        raise InputError("a channel map must be a table", source=source)
    data = dict(data)
    rate = data.pop("sample_rate", None)
    if rate is not None:
        rate = check_sample_rate(rate, source=source)
    specs = {role: spec_from_dict(role, entry, source=source) for role, entry in data.items()}
    return ChannelMap(specs, rate, source)


def load_channel_map(path) -> ChannelMap:
    """Read a TOML channel map.

    Parameters
    ----------
    path : str or Path
        The ``.toml`` file.

    Returns
    -------
    ChannelMap
    """
    from forcestate.io.files import read_toml_file

    source = str(path)
    data = read_toml_file(path, what="channel map")
    return map_from_dict(data, source=source)


def parse_channel_option(text: str) -> ChannelSpec:
    """Parse ``ROLE=NAME[:UNIT][,KEY=VALUE...]`` from the command line.

    The part after the last ``:`` is the unit only when it is a known unit, so names
    containing a colon (``"1:+Z"``) survive.
    """
    source = f"--channel '{text}'"
    role, sep, rest = str(text).partition("=")
    role = role.strip().lower()
    if not sep or role not in MAP_ROLES:
        raise InputError(
            f"must be ROLE=NAME[:UNIT] with ROLE one of {', '.join(MAP_ROLES)}", source=source
        )
    head, *pairs = rest.split(",")
    entry = {}
    name, colon, unit = head.rpartition(":")
    if colon and is_known_unit(unit):
        entry["unit"] = unit.strip()
    else:
        name = head
    if name.strip():
        entry["channel"] = name.strip()
    for pair in pairs:
        key, sep, value = pair.partition("=")
        key = key.strip().lower()
        if not sep or key not in SPEC_KEYS[1:]:
            raise InputError(
                f"'{pair}' must be KEY=VALUE with KEY one of {', '.join(SPEC_KEYS[1:])}",
                source=source,
            )
        entry[key] = value.strip()
    return spec_from_dict(role, entry, source=source)


def build_channel_map(
    channel_map=None, channel_options=(), sample_rate: float | None = None
) -> ChannelMap | None:
    """Combine a map file (or ChannelMap, or dict), ``--channel`` options and a stated rate.

    Returns None when nothing was given (readers then use the roles' own names).
    A role in ``channel_options`` twice is an InputError; one there and in the map is
    the map's entry overridden field by field.
    """
    if channel_map is None:
        base = None
    elif isinstance(channel_map, ChannelMap):
        base = channel_map
    elif isinstance(channel_map, dict):
        base = map_from_dict(channel_map)
    elif isinstance(channel_map, (str, Path)):
        base = load_channel_map(channel_map)
    else:
        raise InputError(f"channel map must be a path, dict or ChannelMap, got {channel_map!r}")
    specs = [
        parse_channel_option(item) if isinstance(item, str) else item for item in channel_options
    ]
    given = set()
    for spec in specs:  # the last would silently win: refused, as a repeated --shape is
        if spec.role in given:
            raise InputError(f"--channel {spec.role} given twice; give each role once")
        given.add(spec.role)
    if specs:
        extra = ChannelMap({spec.role: spec for spec in specs}, None, "--channel")
        base = extra if base is None else base.merged(extra)
    if sample_rate is not None:
        rate = check_sample_rate(sample_rate, source="--sample-rate")
        base = (
            ChannelMap({}, rate, "--sample-rate")
            if base is None
            else replace(base, sample_rate=rate)
        )
    return base
