"""Units of lab data and their conversion to SI.

Every unit belongs to one dimension (force, length, velocity, acceleration, voltage,
time).  A channel whose unit has the dimension of its role converts by a factor; a
channel in volts (V, mV, uV) needs a sensitivity such as ``"10.2 mV/g"`` or
``"2.25 mV/N"``.  Spelling is forgiving: ``um``, ``µm`` and ``micron`` are the same,
as are ``m/s^2``, ``m/s2``, ``m/s**2`` and ``m/s²``.

Case: a unit is looked up in its exact case first (``MN`` is the meganewton, ``mN`` the
millinewton).  Another case is accepted only when it cannot change an SI prefix: ``KN``
is kN and ``mv`` is mV (``K`` and ``v`` are no prefixes), but ``MM`` could be Mm (mega)
or mm (milli), ``MV`` MV or mV and ``GN`` giganewton or gn (standard gravity): those are
refused in one line naming both readings, to be written in their exact case.
"""

from __future__ import annotations

import re

from forcestate.errors import InputError
from forcestate.recording import Role

STANDARD_GRAVITY = 9.80665  # [m/s^2]
INCH = 0.0254  # [m]
FOOT = 0.3048  # [m]
POUND_FORCE = 4.4482216152605  # [N]

# dimension of each role; "time" is the time column
ROLE_DIMENSION = {
    Role.FORCE: "force",
    Role.DISPLACEMENT: "length",
    Role.VELOCITY: "velocity",
    Role.ACCELERATION: "acceleration",
    "time": "time",
}

# each unit in its own case (after :func:`normalise_unit`) -> (dimension, factor to SI)
UNITS = {
    # force [N]
    "N": ("force", 1.0),
    "newton": ("force", 1.0),
    "mN": ("force", 1e-3),
    "kN": ("force", 1e3),
    "MN": ("force", 1e6),
    "lbf": ("force", POUND_FORCE),
    "lb": ("force", POUND_FORCE),
    "kip": ("force", 1e3 * POUND_FORCE),
    "ozf": ("force", POUND_FORCE / 16.0),
    "kgf": ("force", STANDARD_GRAVITY),
    # length [m]
    "m": ("length", 1.0),
    "cm": ("length", 1e-2),
    "mm": ("length", 1e-3),
    "um": ("length", 1e-6),
    "micron": ("length", 1e-6),
    "nm": ("length", 1e-9),
    "in": ("length", INCH),
    "inch": ("length", INCH),
    "mil": ("length", 1e-3 * INCH),
    "ft": ("length", FOOT),
    # velocity [m/s]
    "m/s": ("velocity", 1.0),
    "cm/s": ("velocity", 1e-2),
    "mm/s": ("velocity", 1e-3),
    "um/s": ("velocity", 1e-6),
    "in/s": ("velocity", INCH),
    "ips": ("velocity", INCH),
    "ft/s": ("velocity", FOOT),
    # acceleration [m/s^2]
    "m/s^2": ("acceleration", 1.0),
    "cm/s^2": ("acceleration", 1e-2),
    "mm/s^2": ("acceleration", 1e-3),
    "g": ("acceleration", STANDARD_GRAVITY),
    "g0": ("acceleration", STANDARD_GRAVITY),
    "gn": ("acceleration", STANDARD_GRAVITY),
    "mg": ("acceleration", 1e-3 * STANDARD_GRAVITY),
    "in/s^2": ("acceleration", INCH),
    "ft/s^2": ("acceleration", FOOT),
    # voltage [V]
    "V": ("voltage", 1.0),
    "mV": ("voltage", 1e-3),
    "uV": ("voltage", 1e-6),
    # time [s]
    "s": ("time", 1.0),
    "sec": ("time", 1.0),
    "ms": ("time", 1e-3),
    "us": ("time", 1e-6),
    "min": ("time", 60.0),
}
# the SI prefixes by symbol (µ written u), and the metric units one may precede, by their
# lower-case spelling: a spelling that starts with a prefix letter followed by one of
# them reads as that prefix, whatever the table holds in another case ('MM': mega-m)
SI_PREFIXES = {
    **{"Y": "yotta", "Z": "zetta", "E": "exa", "P": "peta", "T": "tera", "G": "giga"},
    **{"M": "mega", "k": "kilo", "h": "hecto", "d": "deci", "c": "centi", "m": "milli"},
    **{"u": "micro", "n": "nano", "p": "pico", "f": "femto", "a": "atto", "z": "zepto"},
    "y": "yocto",
}
PREFIXED_UNITS = {"n": "N", "m": "m", "s": "s", "v": "V", "g": "g", "m/s": "m/s", "m/s^2": "m/s^2"}

SI_SPELLING = {"force": "N", "length": "m", "velocity": "m/s", "acceleration": "m/s^2"}
SI_SPELLING.update({"voltage": "V", "time": "s"})


def normalise_unit(unit: str) -> str:
    """A canonical spelling of ``unit`` in its own case (``"µm"`` -> ``"um"``,
    ``"m/s²"`` -> ``"m/s^2"``); ``""`` for SI (``""``, ``"-"``, ``"none"``, ``"SI"``, ``"EU"``)."""
    text = str(unit).strip()
    for micro in ("µ", "μ"):
        text = text.replace(micro, "u")
    text = text.replace("²", "^2").replace("**", "^").replace(" ", "")
    text = re.sub(r"/s2$", "/s^2", text, flags=re.IGNORECASE)
    text = re.sub(r"/sec", "/s", text, flags=re.IGNORECASE)
    text = re.sub(r"met(er|re)", "m", text, flags=re.IGNORECASE)
    if text.lower() in ("", "-", "none", "si", "eu"):
        return ""
    return text


def _reading(spelling: str) -> str:
    """``'mm' (milli-m)``: a unit spelling with its prefix named, for a message."""
    prefix, rest = spelling[:1], spelling[1:]
    if prefix in SI_PREFIXES and rest.lower() in PREFIXED_UNITS:
        return f"'{spelling}' ({SI_PREFIXES[prefix]}-{PREFIXED_UNITS[rest.lower()]})"
    return f"'{spelling}' ({UNITS[spelling][0]})" if spelling in UNITS else f"'{spelling}'"


def table_key(unit: str) -> tuple:
    """(the table's spelling of ``unit`` or None, the readings that make it ambiguous).

    The exact case first; else the one spelling equal but for case, unless the change
    of case would change an SI prefix: a spelling that starts with a prefix letter
    followed by a metric unit (``MM``, ``GN``, ``MV``) keeps that prefix, so only the
    table's spellings with the same first letter qualify (``Mn`` -> MN, ``mn`` -> mN);
    when none does, the readings are its prefixed one and the table's.
    """
    text = normalise_unit(unit)
    if text in UNITS:
        return text, ()
    same = [key for key in UNITS if key.lower() == text.lower()]
    prefix, rest = text[:1], text[1:].lower()
    if prefix in SI_PREFIXES and rest in PREFIXED_UNITS:
        kept = [key for key in same if key[0] == prefix]
        if not kept and same:
            return None, (prefix + PREFIXED_UNITS[rest], *same)
        same = kept
    if len(same) > 1:
        return None, tuple(same)
    return (same[0] if same else None), ()


def unit_dimension(unit: str, *, source: str | None = None, channel: str | None = None):
    """(dimension, factor to SI) of ``unit``; raises InputError for an unknown unit or a
    spelling whose case leaves two readings (:func:`table_key`)."""
    key, readings = table_key(unit)
    if readings:
        shown = " or ".join(_reading(spelling) for spelling in readings)
        raise InputError(
            f"unit '{unit}' is ambiguous: {shown}; write it in its exact case",
            source=source,
            channel=channel,
        )
    if key is None:
        raise InputError(
            f"unknown unit '{unit}'; known: N, kN, MN, lbf, m, mm, um, in, m/s, mm/s, in/s, "
            "m/s^2, g, V, mV (with a sensitivity), s, ms",
            source=source,
            channel=channel,
        )
    return UNITS[key]


def is_known_unit(unit: str) -> bool:
    """True when ``unit`` is in the table, or one of its spellings that
    :func:`unit_dimension` refuses as ambiguous (the empty string counts as SI)."""
    key, readings = table_key(unit)
    return not normalise_unit(unit) or key is not None or bool(readings)


def parse_sensitivity(value, unit: str | None = None, *, source=None, channel=None) -> tuple:
    """A sensitivity as (number, electrical unit, physical unit).

    Parameters
    ----------
    value : float or str
        The number (``2.25``) or number with unit (``"2.25 mV/N"``).
    unit : str, optional
        The unit of a bare number (``"mV/N"``); needed unless ``value`` carries it.
    """
    text_unit = unit
    if isinstance(value, str):
        match = re.fullmatch(r"\s*([-+0-9.eE]+)\s*(\S.*)?", value)
        if match is None:
            raise InputError(
                f"sensitivity '{value}' must be a number with a unit like '10.2 mV/g'",
                source=source,
                channel=channel,
            )
        value, text_unit = match.group(1), match.group(2) or unit
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InputError(
            f"sensitivity '{value}' is not a number", source=source, channel=channel
        ) from None
    if not number or number != number or abs(number) == float("inf"):
        raise InputError(
            f"sensitivity must be finite and non-zero, got {number}", source=source, channel=channel
        )
    if not text_unit or "/" not in str(text_unit):
        raise InputError(
            f"sensitivity {number} needs a unit like 'mV/g' or 'V/N'",
            source=source,
            channel=channel,
        )
    electrical, _, physical = str(text_unit).partition("/")
    return number, electrical.strip(), physical.strip()


def scale_to_si(
    unit: str,
    role,
    *,
    sensitivity=None,
    sensitivity_unit: str | None = None,
    source: str | None = None,
    channel: str | None = None,
) -> float:
    """Factor that turns values in ``unit`` into the SI unit of ``role``.

    Parameters
    ----------
    unit : str
        Unit of the values in the file (empty: already SI).
    role : Role or "time"
        What the channel measures.
    sensitivity : float or str, optional
        Transducer sensitivity, needed when ``unit`` is a voltage (``"10.2 mV/g"``).
    sensitivity_unit : str, optional
        Unit of a bare-number sensitivity (``"mV/g"``).

    Returns
    -------
    float
        SI value = factor * file value.
    """
    want = ROLE_DIMENSION[role if role == "time" else Role(role)]
    role_name = str(getattr(role, "value", role))
    if not normalise_unit(unit):
        if sensitivity is not None:
            raise InputError(
                "a sensitivity was given but no unit for the file values (e.g. mV)",
                source=source,
                channel=channel,
            )
        return 1.0
    dimension, factor = unit_dimension(unit, source=source, channel=channel)
    if dimension == "voltage":
        if sensitivity is None:
            raise InputError(
                f'values in {unit} need a sensitivity (e.g. sensitivity = "10.2 mV/g") '
                f"to become {role_name}",
                source=source,
                channel=channel,
            )
        number, electrical, physical = parse_sensitivity(
            sensitivity, sensitivity_unit, source=source, channel=channel
        )
        e_dim, e_factor = unit_dimension(electrical, source=source, channel=channel)
        p_dim, p_factor = unit_dimension(physical, source=source, channel=channel)
        if e_dim != "voltage" or p_dim != want:
            raise InputError(
                f"sensitivity unit '{electrical}/{physical}' does not turn volts into {role_name}",
                source=source,
                channel=channel,
            )
        return factor / (number * e_factor) * p_factor
    if sensitivity is not None:
        raise InputError(
            f"a sensitivity was given but the unit '{unit}' is not a voltage",
            source=source,
            channel=channel,
        )
    if dimension != want:
        raise InputError(
            f"unit '{unit}' is a {dimension}, but the channel is {role_name} "
            f"({SI_SPELLING.get(want, want)})",
            source=source,
            channel=channel,
        )
    return factor
