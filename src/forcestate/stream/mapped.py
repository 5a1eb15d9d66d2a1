"""HDF5 and Zarr records streamed chunk by chunk, mapped by the in-memory reader's rules.

A DAQ file's datasets carry the rig's names (``Load`` in kN, ``Accel Z`` in g, ``LVDT``
in mm); ``--channel``/``--channel-map`` say which is which; without them the datasets
named after the roles are taken (the streaming layout), as the in-memory reader takes
them.  :func:`resolve` picks each role's dataset by that reader's rules, on the file's
datasets unread (:func:`forcestate.io.hdf5.table_of`,
:func:`forcestate.io.raw.pick_channels`: numeric 1-D datasets only, an ambiguous name
refused), takes its scale and offset to SI as that reader does
(:func:`forcestate.io.raw.si_scale`) and the sample rate from the attributes or the stated
rate (:func:`forcestate.io.raw.time_base`); :class:`~forcestate.stream.layout.ScaledColumn`
then reads each span in SI, equal to the record read whole bitwise.  A time dataset is
read in spans for the time base (the in-memory rules on it,
:mod:`forcestate.stream.checks`), and every opened record is checked as a record read
whole is (:func:`checked_source`).

When a role is a 2-D dataset, acceleration or displacement is missing, or the options
name another format (or one no reader takes), :func:`resolve` gives None and the record
is read whole: never a different result.  A Zarr record (a ``.zarr`` folder) is mapped
by the same rules (:func:`resolve_table` on :func:`zarr_table_of`, its arrays unread) in
:func:`open_zarr_mapped`; no reader reads it whole, so a mapping that would need a whole
read is refused in one line, naming why.  :func:`record_source` opens a record of any
format for the streaming engines this way (chunk by chunk where it can, else read whole
and held); :func:`open_source` an HDF5 or Zarr record.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from forcestate.errors import InputError
from forcestate.stream.checks import check_columns
from forcestate.stream.layout import ScaledColumn, zarr_options
from forcestate.stream.source import ArraySource

if TYPE_CHECKING:
    import h5py
    import zarr

STREAMED_OPTIONS = frozenset({"channels", "channel_map", "sample_rate", "strict", "format"})
NEEDED_ROLES = ("force", "acceleration", "displacement")  # what the streaming engine reads


@dataclass(frozen=True)
class Mapping:
    """How a mapped HDF5 or Zarr record reads in SI, its values unread.

    Attributes
    ----------
    datasets : dict
        Role name -> the open h5py dataset or zarr array (1-D), in
        :class:`~forcestate.recording.Role` order; and ``"time"`` -> the time column's
        when the time base is read from one.
    scales : dict
        The same keys -> (scale to SI, offset [file unit]): SI = (stored - offset) * scale.
    sample_rate : float or None
        fs [Hz] (None: the time column gives it, :attr:`time_base`).
    n_samples : int
        Samples of every channel.
    channels : tuple of dict
        Each channel as :meth:`forcestate.recording.Channel.to_dict` writes it for the
        record read whole.
    start_time : float
        Time of the first sample [s] (without a time column).
    time_name : str or None
        The time column's name in the file.
    time_base : callable or None
        ``time_base(time=column)`` -> (fs [Hz], start [s], warnings) of the SI time
        column read in spans (:func:`forcestate.io.raw.time_base`).
    warnings : tuple of str
        The reader's warnings about the table.
    """

    datasets: dict[str, h5py.Dataset | zarr.Array]
    scales: dict[str, tuple[float, float]]
    sample_rate: float | None
    n_samples: int
    channels: tuple[dict[str, object], ...]
    start_time: float = 0.0
    time_name: str | None = None
    time_base: Callable[..., tuple] | None = None
    warnings: tuple[str, ...] = ()


def streamable_options(read_options: dict | None) -> bool:
    """The options are read_recording's HDF5 options (no other format, no unknown key)."""
    options = dict(read_options or {})
    return not set(options) - STREAMED_OPTIONS and options.get("format") in (None, "hdf5")


def resolve(handle, source: str, read_options: dict | None) -> Mapping | None:
    """The :class:`Mapping` of an open HDF5 file under ``read_options``, None when the
    record must be read whole (see the module docstring).

    Parameters
    ----------
    handle : h5py.File
        The open file.
    source : str
        The file, for the messages.
    read_options : dict
        ``channels``, ``channel_map``, ``sample_rate`` [Hz], ``strict``, ``format``, as
        :func:`forcestate.io.read_recording` takes them (combined into a channel map as
        :func:`forcestate.io.raw.finish` does).

    Raises
    ------
    InputError
        What :func:`resolve_table` raises.
    """
    from forcestate.io.hdf5 import table_of

    table = table_of(handle, source, read=lambda dataset: dataset)  # names, units, rates
    mapping = resolve_table(table, read_options)
    return mapping if isinstance(mapping, Mapping) else None


def resolve_table(table, read_options: dict | None) -> Mapping | str:
    """The :class:`Mapping` of a table of unread 1-D columns under ``read_options``, or
    why it cannot be read unread (a phrase): the in-memory reader's rules, for every
    format the streaming engine reads (HDF5: :func:`resolve`; Zarr: :func:`open_zarr_mapped`).

    Parameters
    ----------
    table : forcestate.io.raw.RawTable
        The record's channels, each :class:`~forcestate.io.raw.RawChannel` holding its
        stored column unread (an h5py dataset or a zarr array) as ``values``.
    read_options : dict
        As :func:`resolve` takes them.

    Returns
    -------
    Mapping or str
        The mapping; or, when the values would have to be read whole (a 2-D column, a
        role the streaming engine needs not mapped), the reason.

    Raises
    ------
    InputError
        What the in-memory reader raises before it reads the values: a name not found,
        an ambiguous or duplicate name, an unknown unit or one of another dimension,
        unequal lengths, too few samples, a rate attribute that disagrees with the stated
        rate or another, ...
    """
    from forcestate.io.channelmap import build_channel_map
    from forcestate.io.raw import (
        check_enough,
        check_length,
        check_scale,
        pick_channels,
        si_channel,
        si_scale,
        spec_of,
        time_base,
    )
    from forcestate.recording import Role

    options, source = dict(read_options or {}), table.source
    channel_map = build_channel_map(
        options.get("channel_map"), options.get("channels", ()), options.get("sample_rate")
    )
    picked = pick_channels(table, channel_map)
    time_raw = picked.pop("time", None)
    missing = [role for role in NEEDED_ROLES if role not in picked]
    if missing:
        return (
            f"no {missing[0]} channel (the streaming identification needs force, "
            f"acceleration and displacement; name one with --channel {missing[0]}=NAME)"
        )
    columns = [*picked.values(), *([] if time_raw is None else [time_raw])]
    two_d = [raw for raw in columns if raw.values.ndim != 1]
    if two_d:  # an (n, 1) or (1, n) column: read whole, squeezed
        return f"'{two_d[0].name}' has shape {tuple(two_d[0].values.shape)}, not 1-D"
    scales, channels, n = {}, [], None
    for role_name, raw in picked.items():
        role, spec = Role(role_name), spec_of(channel_map, role_name)
        unit, scale = si_scale(raw, spec, role, source)
        check_scale(scale, unit, spec, source, raw.name)
        size = int(raw.values.shape[0])
        check_length(size, n, picked["force"], raw, source)
        n = size
        scales[role_name] = (scale, spec.offset)
        channels.append(si_channel(raw, role, np.empty(0), unit, scale, spec).to_dict())
    check_enough(n, source)
    datasets = {role: raw.values for role, raw in picked.items()}
    if time_raw is None:
        rate, start, _ = time_base(table, picked, None, channel_map, n)  # no warnings unread
        channels = tuple(channels)
        return Mapping(datasets, scales, float(rate), n, channels, start, warnings=table.warnings)
    spec = spec_of(channel_map, "time")
    unit, scale = si_scale(time_raw, spec, "time", source)
    check_scale(scale, unit, spec, source, time_raw.name)
    datasets["time"], scales["time"] = time_raw.values, (scale, spec.offset)
    timing = partial(time_base, table, picked, time_raw, channel_map, n)
    return Mapping(
        datasets, scales, None, n, tuple(channels), 0.0, time_raw.name, timing, table.warnings
    )


def _open(path, read_options) -> tuple:
    """(the checked path, the open h5py file), with the in-memory reader's messages."""
    from forcestate.io.hdf5 import import_h5py
    from forcestate.io.readers import checked_format

    path = checked_format(path, (read_options or {}).get("format"))[0]
    h5py = import_h5py(str(path))
    try:
        return path, h5py.File(path, "r")
    except OSError as exc:
        raise InputError(f"not a readable HDF5 file ({exc})", source=str(path)) from None


def _resolved(handle, path, read_options) -> Mapping | None:
    """:func:`resolve`, an unreadable file's metadata refused as when read whole."""
    try:
        return resolve(handle, str(path), read_options)
    except OSError as exc:
        raise InputError(f"not a readable HDF5 file ({exc})", source=str(path)) from None


def streams_mapped(path, read_options: dict | None) -> bool:
    """Whether :func:`open_mapped` streams the record (its mapping resolves, unread);
    False too when it is refused (the whole read then says why)."""
    if not streamable_options(read_options):
        return False
    try:
        path, handle = _open(path, read_options)
    except InputError:
        return False
    try:
        return _resolved(handle, path, read_options) is not None
    except InputError:
        return False
    finally:
        handle.close()


def strict_of(read_options: dict | None) -> bool:
    """Whether magnitudes and kinematics refuse (``strict``, the default; ``--lenient``
    makes them warnings), as :func:`forcestate.io.read_recording` takes it."""
    return bool((read_options or {}).get("strict", True))


def open_mapped(path, read_options: dict | None):
    """The HDF5 record under ``read_options`` as a checked chunked source, or None when it
    must be read whole.

    Returns
    -------
    ArraySource or None
        Its columns the datasets (or their :class:`~forcestate.io.hdf5.DirectSpans`),
        in a :class:`~forcestate.stream.layout.ScaledColumn` unless already SI; checked
        and described as the record read whole (:func:`checked_source`).  Close it with
        ``close()``.
    """
    from forcestate.io.hdf5 import direct_or_dataset

    if not streamable_options(read_options):
        return None
    path, handle = _open(path, read_options)
    try:
        mapping = _resolved(handle, path, read_options)
    except InputError:
        handle.close()
        raise
    if mapping is None:
        handle.close()
        return None
    stored = {key: direct_or_dataset(dataset) for key, dataset in mapping.datasets.items()}
    direct = [c for key, c in stored.items() if c is not mapping.datasets[key]]

    def close():
        for spans in direct:
            spans.close()
        handle.close()

    return checked_source(mapping, str(path), stored, close, strict=strict_of(read_options))


def checked_source(
    mapping: Mapping, name: str, stored: dict | None = None, close=None, *, strict: bool = True
) -> ArraySource:
    """The :class:`ArraySource` of a :class:`Mapping`, checked as the record read whole is.

    Parameters
    ----------
    mapping : Mapping
        The resolved record.
    name : str
        The record, for the messages.
    stored : dict, optional
        The mapping's keys -> the column to read (default ``mapping.datasets``; for HDF5
        their :class:`~forcestate.io.hdf5.DirectSpans` where the layout allows).
    close : callable, optional
        Releases the file (called when a check refuses the record, and by the source's
        ``close()``).
    strict : bool
        Magnitudes and kinematics refuse (else they are warnings).

    Returns
    -------
    ArraySource
        Each column in a :class:`~forcestate.stream.layout.ScaledColumn` unless already
        SI; its description the channels of the record read whole and the warnings of
        its checks (:func:`forcestate.stream.checks.check_columns`); its ``start_time``
        [s] the time base's.

    Raises
    ------
    InputError
        The in-memory reader's refusal (the file released first).
    """
    from forcestate.identification import RecordSummary

    stored = mapping.datasets if stored is None else stored
    columns = {}
    for key, column in stored.items():
        scale, offset = mapping.scales[key]
        plain = scale == 1.0 and offset == 0.0  # as read whole: the values unchanged
        columns[key] = column if plain else ScaledColumn(column, scale, offset)
    names = {channel["role"]: channel["name"] for channel in mapping.channels}
    names["time"] = mapping.time_name
    timing = mapping.time_base or (mapping.sample_rate, mapping.start_time, [])
    roles = {key: column for key, column in columns.items() if key != "time"}
    try:
        rate, start, warnings = check_columns(columns, names, name, timing=timing, strict=strict)
        source = ArraySource(rate, **roles, name=name)
    except Exception:
        if close is not None:
            close()
        raise
    warnings = tuple(dict.fromkeys([*mapping.warnings, *warnings]))
    source.description = RecordSummary(
        source.name, source.sample_rate, source.n_samples, mapping.channels, warnings
    )
    source.start_time = float(start)
    if close is not None:
        source.close = close
    return source


def _zarr_group(path):
    """The open Zarr group of a ``.zarr`` folder, and its members sorted by path (as
    h5py visits an HDF5 file), with one-line refusals."""
    path = Path(path)
    if not path.is_dir():
        raise InputError("Zarr record not found", source=str(path))
    try:
        import zarr
    except ImportError:
        raise InputError("reading Zarr needs the 'zarr' package", source=str(path)) from None
    try:
        group = zarr.open_group(str(path), mode="r")
        return group, _arrays_of(group)
    except Exception as exc:  # zarr raises many kinds (JSON, Unicode, Type) for a broken store
        raise InputError(
            f"not a readable Zarr record ({type(exc).__name__})", source=str(path)
        ) from None


def _arrays_of(group) -> list:
    """(path, zarr.Array) of every array of a Zarr group, sorted by path."""
    import zarr

    members = sorted(group.members(max_depth=None), key=lambda item: item[0].split("/"))
    return [(name, item) for name, item in members if isinstance(item, zarr.Array)]


def zarr_table_of(group, source: str, members=None):
    """The 1-D numeric arrays of an open Zarr group, unread, as
    :func:`forcestate.io.hdf5.table_of` lists an HDF5 file's datasets.

    Names are the array paths (``"rig/Load"``); the unit is the ``unit``/``units``/
    ``unit_string`` attribute (:func:`forcestate.io.hdf5.unit_attribute`); the sample
    rate [Hz] an array's (or its group's) rate attribute, else the root's, else a scalar
    array named ``sample_rate``/``fs``/``sampling_rate``
    (:func:`forcestate.io.hdf5._rate_from_attributes`: ``sample_rate``, ``fs``, ...
    [Hz] or ``dt``, ``wf_increment``, ... [s]).

    Parameters
    ----------
    group : zarr.Group
        The open record.
    source : str
        The record, for the messages.
    members : list of (str, zarr.Array), optional
        Its arrays by path, in order (default: every array of the group, sorted by path).

    Returns
    -------
    forcestate.io.raw.RawTable
        Each :class:`~forcestate.io.raw.RawChannel` holding its array unread (1-D, or
        (n, 1)/(1, n) as the HDF5 reader lists them).
    """
    from forcestate.io.hdf5 import table_of_arrays

    arrays = []
    for name, array in _arrays_of(group) if members is None else members:
        parent = name.rsplit("/", 1)[0] if "/" in name else None
        at = None if parent is None else (group[parent].attrs, f"/{parent}")
        arrays.append((name, array, at))
    return table_of_arrays(
        arrays, group.attrs, source, read=lambda array: array, what="arrays in the Zarr record"
    )


def open_zarr_mapped(path, read_options: dict | None) -> ArraySource:
    """A Zarr record as a checked chunked source (:func:`checked_source`): each role's
    array picked (the arrays named after the roles, or those ``--channel``/
    ``--channel-map`` name), scaled and offset by :func:`resolve_table`.

    Raises
    ------
    InputError
        What :func:`resolve_table` and the checks raise; or, when the mapping cannot be
        read unread (a 2-D array, a role not mapped, ...), why: a Zarr record has no
        whole-file reader to fall back to.
    """
    group, members = _zarr_group(path)
    mapping = resolve_table(zarr_table_of(group, str(path), members), read_options)
    if isinstance(mapping, str):
        raise InputError(
            "a Zarr record is streamed, never read whole, and this one cannot be read "
            f"unread: {mapping}",
            source=str(path),
        )
    return checked_source(mapping, str(path), strict=strict_of(read_options))


def open_hdf5_record(path, read_options: dict | None = None):
    """An ``.h5``/``.hdf5`` record opened for chunked reading and checked
    (:func:`checked_source`, ``strict`` from the options), or None when it must be read
    whole: mapped by ``read_options`` (none: the datasets named after the roles) when
    :func:`resolve` maps it unread."""
    return open_mapped(path, read_options or {})


def record_source(path, read_options: dict | None = None) -> ArraySource:
    """A record of any readable format as a source for the streaming identification.

    An ``.h5``/``.hdf5`` record is opened for chunked reading when its ``read_options``
    (none: the datasets named after the roles, the streaming layout) map it unread
    (:func:`open_hdf5_record`), as is a ``.zarr`` record (:func:`open_zarr_mapped`, which
    refuses a mapping it cannot read unread; ``format`` is refused for Zarr,
    :func:`forcestate.stream.layout.zarr_options`); any other file is read whole by
    :func:`forcestate.io.read_recording` with ``read_options`` (channel map, channels,
    format, ...) and held in memory.  Either way it is checked as a record read whole
    (same refusals, same warnings).  Close it with ``close()``.
    """
    path = Path(path)
    if path.suffix.lower() == ".zarr":  # no other reader reads Zarr
        zarr_options(path, read_options)  # the options it cannot take, refused
        return open_zarr_mapped(path, read_options)
    if path.suffix.lower() in (".h5", ".hdf5"):
        source = open_hdf5_record(path, read_options)  # None: read it whole
        if source is not None:
            return source
    from forcestate.io import read_recording

    rec = read_recording(path, **(read_options or {}))
    if rec.acceleration is None or rec.displacement is None:
        raise InputError(
            "the streaming identification needs force, acceleration and displacement channels",
            source=str(path),
        )
    return ArraySource.of_recording(rec, str(path))


def open_source(path, sample_rate: float | None = None, strict: bool = True) -> ArraySource:
    """Open an HDF5 (``.h5``/``.hdf5``) or Zarr (``.zarr``) record for chunked reading.

    1-D datasets ``force``, ``acceleration``, ``displacement`` (``velocity`` optional),
    in the units their ``unit`` attributes state, as read whole (:mod:`.layout`; none: SI),
    and the sample rate [Hz] of the attributes (``sample_rate`` on the root, ...) or a
    ``time`` dataset, which a stated ``sample_rate`` must agree with (or gives it, when
    the file states none).  Checked as a record read whole is (:func:`checked_source`;
    ``strict=False``, as ``--lenient``: magnitudes are warnings); an HDF5 record that
    cannot be read in chunks (a 2-D column) is read whole.  Close it with
    ``source.close()``.
    """
    path = Path(path)
    if path.suffix.lower() not in (".h5", ".hdf5", ".zarr"):
        raise InputError("streaming reads .h5, .hdf5 or .zarr records", source=str(path))
    options = {"strict": bool(strict)}
    if sample_rate is not None:
        options["sample_rate"] = sample_rate
    return record_source(path, options)
