"""From a file's raw channels to a validated SI :class:`~forcestate.recording.Recording`.

Every format reader only extracts a :class:`RawTable` (named arrays with the units and
time base the file states); :func:`assemble` then applies the channel map, converts to
SI, validates and collects warnings, the same way for every format.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from forcestate.errors import InputError
from forcestate.io import validate
from forcestate.io.channelmap import ChannelMap, ChannelSpec
from forcestate.io.units import normalise_unit, scale_to_si
from forcestate.recording import MOTION_ROLES, Channel, Recording, Role, check_sample_rate

TIME_NAMES = ("time", "t", "times")
RATE_RTOL = 1e-3  # a stated rate and the file's time base must agree this well
TIME_UNIT_RATE = 20.0  # [Hz] an unlabelled time column giving less is probably not in s


@dataclass(frozen=True)
class RawChannel:
    """One channel as stored in a file.

    Attributes
    ----------
    name : str
        Name in the file (for nested formats, the path, e.g. ``"group/force"``).
    values : ndarray, shape (n_samples,)
        The stored numbers (any unit; may hold NaN, checked later); or the file's dataset
        unread, to pick channels by name (:func:`pick_channels`).
    unit : str
        Unit label stored with the channel (empty: unknown, taken as SI).
    sample_rate : float or None
        Rate [Hz] stored with the channel (waveform increment), if any.
    start_time : float
        Time of the first sample [s], when the file states it.
    role_hint : str or None
        Role the format itself declares (e.g. UFF ordinate data type 12 = acceleration).
    description : str
        What the format says about the channel (node, direction, ...).
    """

    name: str
    values: np.ndarray
    unit: str = ""
    sample_rate: float | None = None
    start_time: float = 0.0
    role_hint: str | None = None
    description: str = ""


@dataclass(frozen=True)
class RawTable:
    """All channels of one file.

    Attributes
    ----------
    channels : tuple of RawChannel
        In file order.
    source : str
        The file.
    sample_rate : float or None
        A file-level rate [Hz] (attribute, scalar variable), if any.
    warnings : tuple of str
        Anything the reader noticed.
    """

    channels: tuple[RawChannel, ...]
    source: str
    sample_rate: float | None = None
    warnings: tuple[str, ...] = field(default_factory=tuple)

    def names(self) -> list:
        return [ch.name for ch in self.channels]


def _find(table: RawTable, name: str, role: str) -> RawChannel:
    exact = [ch for ch in table.channels if ch.name == name]
    if not exact:
        exact = [ch for ch in table.channels if ch.name.strip().lower() == name.strip().lower()]
    if not exact:
        short = [ch for ch in table.channels if ch.name.rsplit("/", 1)[-1] == name]
        exact = short
    if len(exact) == 1:
        return exact[0]
    if len(exact) > 1:
        raise InputError(
            f"{len(exact)} channels are named '{name}' ({', '.join(c.name for c in exact)})",
            source=table.source,
            channel=role,
        )
    available = ", ".join(f"'{n}'" for n in table.names()[:12]) or "none"
    raise InputError(
        f"no channel '{name}' for {role}; the file has {available}",
        source=table.source,
        channel=role,
    )


def _default(table: RawTable, role: str) -> RawChannel | None:
    names = (role,) if role != "time" else TIME_NAMES
    by_name = [ch for ch in table.channels if ch.name.rsplit("/", 1)[-1].lower() in names]
    if len(by_name) == 1:
        return by_name[0]
    if len(by_name) > 1:
        raise InputError(
            f"{len(by_name)} channels could be {role} ({', '.join(c.name for c in by_name)}); "
            f"choose one with --channel {role}=NAME",
            source=table.source,
        )
    hinted = [ch for ch in table.channels if ch.role_hint == role]
    if len(hinted) == 1:
        return hinted[0]
    if len(hinted) > 1:
        raise InputError(
            f"{len(hinted)} channels are {role} ({', '.join(c.name for c in hinted)}); "
            f"choose one with --channel {role}=NAME",
            source=table.source,
        )
    return None


def _check_duplicates(table: RawTable) -> None:
    seen = set()
    for name in table.names():
        key = name.strip().lower()
        if key in seen:
            raise InputError(f"duplicate channel '{name}'", source=table.source)
        seen.add(key)


def spec_of(channel_map: ChannelMap | None, role: str) -> ChannelSpec:
    """The map's spec of ``role``, or the default one (the role's own name, SI)."""
    return (channel_map.get(role) if channel_map else None) or ChannelSpec(role)


def si_scale(raw: RawChannel, spec: ChannelSpec, role, source: str) -> tuple:
    """(unit label, scale to SI) of a raw channel under its spec; reads no values.

    SI value = (stored value - ``spec.offset``) * scale, the scale including the sign and
    the sensitivity (:func:`forcestate.io.units.scale_to_si`, whose errors it raises).
    """
    unit = spec.unit if spec.unit is not None else raw.unit
    scale = spec.sign * scale_to_si(
        unit,
        role,
        sensitivity=spec.sensitivity,
        sensitivity_unit=spec.sensitivity_unit,
        source=source,
        channel=raw.name,
    )
    return unit, scale


def check_scale(scale: float, unit: str, spec: ChannelSpec, source: str, name: str) -> None:
    """Refuse a scale to SI that over- or underflowed (not finite, or zero)."""
    if not (np.isfinite(scale) and scale != 0):
        raise InputError(
            f"the scale to SI ({unit or 'SI'}, sensitivity {spec.sensitivity}) is {scale:.3g}: "
            "the sensitivity or unit over- or underflows",
            source=source,
            channel=name,
        )


def si_channel(raw: RawChannel, role: Role, data, unit: str, scale: float, spec) -> Channel:
    """The :class:`Channel` of SI ``data`` read from ``raw`` (its unit label, scale and
    offset in SI, as a recording lists them)."""
    label = unit if normalise_unit(unit) else role.si_unit
    return Channel(raw.name, role, data, label, scale, spec.offset * scale)


def _convert(raw: RawChannel, spec: ChannelSpec, role, source: str) -> tuple:
    """(SI values, unit label, scale to SI, (min, max) of the SI values) of a raw channel."""
    unit, scale = si_scale(raw, spec, role, source)
    values, extremes = validate.finite_extremes(raw.values, source=source, channel=raw.name)
    check_scale(scale, unit, spec, source, raw.name)
    if spec.offset == 0.0 and scale == 1.0:
        return values, unit, scale, extremes
    with np.errstate(over="ignore", invalid="ignore"):
        scaled = values - spec.offset
        scaled *= scale
    scaled, extremes = validate.finite_extremes(scaled, source=source, channel=raw.name)
    return scaled, unit, scale, extremes


def _stated_rates(table: RawTable, chosen) -> list:
    """(channel name or None, rate [Hz]) of the rate each chosen channel states: its own,
    or the file's (name None) for the channels without one, listed once."""
    rates = [(ch.name, ch.sample_rate) for ch in chosen if ch.sample_rate is not None]
    inherits = len(rates) < len(chosen)
    if table.sample_rate is not None and inherits:
        rates.append((None, table.sample_rate))
    return rates


def _checked_rates(rates: list, source: str) -> list:
    """``rates`` after refusing a rate that is not finite and positive (a negative or zero
    step: ``wf_increment`` < 0, ``dt`` = 0), naming the channel that states it."""
    for name, rate in rates:
        if name is None:
            check_sample_rate(rate, source=source)
        elif not (np.isfinite(rate) and rate > 0):
            raise InputError(
                f"states a sample rate of {rate:.6g} Hz; it must be finite and positive",
                source=source,
                channel=name,
            )
    return rates


def _by(name) -> str:
    return "by the file" if name is None else f"by channel '{name}'"


def _time_column_rate(table, chosen, time_raw, channel_map, time, n) -> tuple:
    """(fs [Hz], start [s], warnings) of a time column, which every rate the file states
    for the chosen channels must agree with; ``time``: its SI values (read whole here
    when None; or a column read in spans, :class:`forcestate.stream.checks.SpanColumn`)."""
    source = table.source
    spec = spec_of(channel_map, "time")
    if time is None:
        time = _convert(time_raw, spec, "time", source)[0]
    if time.size != n:
        raise InputError(
            f"has {time.size} samples but force has {n}", source=source, channel=time_raw.name
        )
    rate, start, warnings = validate.time_base(time, source=source, channel=time_raw.name)
    origin = f"the time column '{time_raw.name}'"
    stated = _checked_rates(_stated_rates(table, chosen), source)
    for name, value in stated:
        if not np.isclose(rate, value, rtol=RATE_RTOL):
            raise InputError(
                f"{origin} gives {rate:.6g} Hz but a sample rate of {value:.6g} Hz was stated "
                f"{_by(name)}",
                source=source,
            )
    unit = spec.unit if spec.unit is not None else time_raw.unit
    confirmed = stated or (channel_map is not None and channel_map.sample_rate is not None)
    if rate < TIME_UNIT_RATE and not normalise_unit(unit) and not confirmed:
        warnings = [
            *warnings,
            f"{source}: the time column '{time_raw.name}' states no unit and gives "
            f"{rate:.6g} Hz; if it is not in seconds, state its unit "
            f"(e.g. --channel time={time_raw.name}:ms)",
        ]
    return rate, start, warnings


def _time_base(table, chosen, time_raw, channel_map, n, time=None) -> tuple:
    source = table.source
    stated = None if channel_map is None else channel_map.sample_rate
    warnings = []
    if time_raw is not None:
        rate, start, warnings = _time_column_rate(table, chosen, time_raw, channel_map, time, n)
        origin = f"the time column '{time_raw.name}'"
    else:
        rates = _checked_rates(_stated_rates(table, chosen), source)
        own = [(name, rate) for name, rate in rates if name is not None]
        if rates:
            values = np.array([rate for _, rate in rates])
            if np.ptp(values) > RATE_RTOL * values.min():
                inherited = dict(rates).get(None)
                listed = ", ".join(
                    f"'{ch.name}' {ch.sample_rate:.6g} Hz"
                    if ch.sample_rate is not None
                    else f"'{ch.name}' {inherited:.6g} Hz (the file's)"
                    for ch in chosen
                )
                raise InputError(f"channels have different sample rates: {listed}", source=source)
        if own:
            rate, origin = float(own[0][1]), "the file's channel metadata"
            start = float(chosen[0].start_time)
        elif table.sample_rate is not None:
            rate, start, origin = table.sample_rate, 0.0, "the file's sample rate"
        elif stated is not None:
            return stated, 0.0, []
        else:
            raise InputError(
                "no time column and no sample rate; give --sample-rate HZ "
                "(or sample_rate in the channel map)",
                source=source,
            )
    rate = check_sample_rate(rate, source=source)
    if stated is not None and not np.isclose(rate, stated, rtol=RATE_RTOL):
        raise InputError(
            f"{origin} gives {rate:.6g} Hz but a sample rate of {stated:.6g} Hz was stated",
            source=source,
        )
    return rate, start, warnings


def check_channels(channels: dict, extremes: dict, rate: float, source: str, strict: bool) -> list:
    """The warnings of the SI channels' checks (constant, clipped, cycles, kinematics,
    magnitudes), or the InputError of the first that fails; ``extremes`` by role.

    ``channels``: :class:`~forcestate.recording.Role` -> :class:`Channel`, whose data may
    be a column read in spans (a streamed record's, :mod:`forcestate.stream.checks`): every
    check passes over it in blocks, or reads its middle (the kinematics).
    """
    warnings = []
    measured = channels.get(Role.ACCELERATION)
    for role, channel in channels.items():
        validate.check_not_constant(
            channel.data, source=source, channel=channel.name, extremes=extremes[role]
        )
        warnings += validate.check_clipping(
            channel.data,
            source=source,
            channel=channel.name,
            extremes=extremes[role],
            role=role,
            acceleration=None if measured is None else measured.data,
        )
    force = channels[Role.FORCE]
    warnings += validate.check_cycles(
        force.data, source=source, channel=force.name, extremes=extremes[Role.FORCE]
    )
    if Role.DISPLACEMENT in channels and Role.ACCELERATION in channels:
        x, a = channels[Role.DISPLACEMENT], channels[Role.ACCELERATION]
        warnings += validate.check_kinematics(
            x.data, a.data, rate, source=source, names=(x.name, a.name), strict=strict
        )
    by_role = {role.value: (ch.name, ch.data) for role, ch in channels.items()}
    by_value = {role.value: extremes[role] for role in channels}
    warnings += validate.check_magnitudes(by_role, source=source, strict=strict, extremes=by_value)
    return warnings


def pick_channels(table: RawTable, channel_map: ChannelMap | None) -> dict:
    """Which raw channel is each role (``time`` included), by the map or the defaults.

    The names alone decide (no values are read), so the table's channels may hold the
    file's datasets unread.

    Returns
    -------
    dict
        Role name -> :class:`RawChannel`, in the order ``time``, then
        :class:`~forcestate.recording.Role`'s.

    Raises
    ------
    InputError
        Duplicate names, a mapped name not found or ambiguous, no force or no motion
        channel, one channel mapped to two roles.
    """
    source = table.source
    _check_duplicates(table)
    picked = {}
    for role in ("time", *(r.value for r in Role)):
        spec = channel_map.get(role) if channel_map else None
        if spec is not None and spec.channel is not None:
            picked[role] = _find(table, spec.channel, role)
        else:
            found = _default(table, role)
            if found is not None:
                picked[role] = found
    if "force" not in picked:
        raise InputError(
            "missing column 'force' (no force channel); the file has "
            f"{', '.join(table.names()[:12]) or 'none'}; "
            "name one with --channel force=NAME",
            source=source,
        )
    if not any(r.value in picked for r in MOTION_ROLES):
        raise InputError(
            "no motion channel (displacement, velocity or acceleration); "
            "name one with --channel ROLE=NAME",
            source=source,
        )
    users = {}
    for role, raw in picked.items():
        if raw.name in users:
            raise InputError(
                f"is mapped to both {users[raw.name]} and {role}", source=source, channel=raw.name
            )
        users[raw.name] = role
    return picked


def check_length(size: int, n: int | None, force: RawChannel, raw: RawChannel, source) -> None:
    """Refuse a channel of ``size`` samples when the channels before it have ``n``."""
    if n is not None and size != n:
        raise InputError(
            f"has {size} samples but '{force.name}' has {n}", source=source, channel=raw.name
        )


def check_enough(n: int, source: str) -> None:
    """Refuse a record of fewer than 16 samples."""
    if n < 16:
        raise InputError(f"only {n} samples; at least 16 are needed", source=source)


def time_base(table: RawTable, picked: dict, time_raw, channel_map, n: int, time=None) -> tuple:
    """(fs [Hz], start time [s], warnings) of the picked channels (see :func:`assemble`);
    without a time channel (``time_raw`` None) no values are read.

    With one, the rate comes from its values (``time``: the SI time column already read
    and checked finite, e.g. a streamed record's read in spans; None: read here), and
    every rate the file states for the picked channels (their own, or the file's they
    inherit) must agree with it, as a stated ``--sample-rate`` must.
    """
    return _time_base(table, list(picked.values()), time_raw, channel_map, n, time)


def assemble(
    table: RawTable, channel_map: ChannelMap | None = None, *, strict: bool = True
) -> Recording:
    """Map, convert, validate: the :class:`Recording` of a file's raw channels.

    Parameters
    ----------
    table : RawTable
        What the reader extracted.
    channel_map : ChannelMap, optional
        Which channel is which role, in which unit.  Without one, channels named after
        the roles (``force``, ``acceleration``, ...) or declared by the format are used.
    strict : bool
        When True, magnitudes and kinematic inconsistencies that suggest a wrong unit
        are errors; when False they are warnings.

    Returns
    -------
    Recording
    """
    source = table.source
    picked = pick_channels(table, channel_map)
    time_raw = picked.pop("time", None)
    channels, extremes = {}, {}
    n = None
    for role_name, raw in picked.items():
        role, spec = Role(role_name), spec_of(channel_map, role_name)
        data, unit, scale, extremes[role] = _convert(raw, spec, role, source)
        check_length(data.size, n, picked["force"], raw, source)
        n = data.size
        channels[role] = si_channel(raw, role, data, unit, scale, spec)
    check_enough(n, source)
    rate, start, warnings = time_base(table, picked, time_raw, channel_map, n)
    warnings = [
        *table.warnings,
        *warnings,
        *check_channels(channels, extremes, rate, source, strict),
    ]
    return Recording(
        sample_rate=rate,
        channels=channels,
        start_time=start,
        source=source,
        warnings=tuple(dict.fromkeys(warnings)),
    )


def finish(
    table: RawTable,
    *,
    sample_rate: float | None = None,
    channel_map=None,
    channels=(),
    strict: bool = True,
) -> Recording:
    """Combine the reader options into a channel map and :func:`assemble` the table.

    Parameters
    ----------
    table : RawTable
        What the reader extracted.
    sample_rate : float, optional
        Stated fs [Hz] (checked against the file's time base when it has one).
    channel_map : str, Path, dict or ChannelMap, optional
        A TOML map file or an already parsed map.
    channels : sequence of str or ChannelSpec
        ``ROLE=NAME[:UNIT][,KEY=VALUE...]`` entries overriding the map.
    strict : bool
        See :func:`assemble`.
    """
    from forcestate.io.channelmap import build_channel_map

    mapping = build_channel_map(channel_map, channels, sample_rate)
    return assemble(table, mapping, strict=strict)
