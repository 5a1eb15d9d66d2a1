"""HDF5 records read with reader options, streamed when the mapping resolves unread.

A DAQ file's datasets carry the rig's names (``Load`` in kN, ``Accel Z`` in g, ``LVDT``
in mm); ``--channel``/``--channel-map`` say which is which.  :func:`resolve` picks each
role's dataset by the in-memory reader's rules, on the file's datasets unread
(:func:`forcestate.io.hdf5.table_of`, :func:`forcestate.io.raw.pick_channels`), takes
its scale and offset to SI as that reader does (:func:`forcestate.io.raw.si_scale`) and
the sample rate from the attributes or the stated rate
(:func:`forcestate.io.raw.time_base`); :class:`~forcestate.stream.layout.ScaledColumn`
then reads each span in SI, equal to the record read whole bitwise.

When the time base needs a time dataset, a role is a 2-D dataset, acceleration or
displacement is missing, or the options name another format (or one no reader takes),
:func:`resolve` gives None and the record is read whole: never a different result.
:func:`record_source` opens a record of any format for the streaming engines this way
(chunk by chunk where it can, else read whole and held).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from forcestate.errors import InputError
from forcestate.stream.layout import zarr_options
from forcestate.stream.source import ArraySource, _checked, _open_layout, open_source

if TYPE_CHECKING:
    import h5py

STREAMED_OPTIONS = frozenset({"channels", "channel_map", "sample_rate", "strict", "format"})
NEEDED_ROLES = ("force", "acceleration", "displacement")  # what the streaming engine reads


@dataclass(frozen=True)
class Mapping:
    """How a mapped HDF5 record reads in SI, its values unread.

    Attributes
    ----------
    datasets : dict
        Role name -> the open h5py dataset (1-D), in :class:`~forcestate.recording.Role`
        order.
    scales : dict
        Role name -> (scale to SI, offset [file unit]): SI = (stored - offset) * scale.
    sample_rate : float
        fs [Hz].
    n_samples : int
        Samples of every channel.
    channels : tuple of dict
        Each channel as :meth:`forcestate.recording.Channel.to_dict` writes it for the
        record read whole.
    """

    datasets: dict[str, h5py.Dataset]
    scales: dict[str, tuple[float, float]]
    sample_rate: float
    n_samples: int
    channels: tuple[dict[str, object], ...]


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
        What the in-memory reader raises before it reads the values: a name not found,
        an ambiguous or duplicate name, an unknown unit or one of another dimension,
        unequal lengths, a rate attribute that disagrees with the stated rate, ...
    """
    from forcestate.io.channelmap import build_channel_map
    from forcestate.io.hdf5 import table_of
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

    options = dict(read_options or {})
    table = table_of(handle, source, read=lambda dataset: dataset)  # names, units, rates
    channel_map = build_channel_map(
        options.get("channel_map"), options.get("channels", ()), options.get("sample_rate")
    )
    picked = pick_channels(table, channel_map)
    if "time" in picked or any(role not in picked for role in NEEDED_ROLES):
        return None  # a time dataset to read, or the whole read's own refusal
    if any(raw.values.ndim != 1 for raw in picked.values()):
        return None  # an (n, 1) or (1, n) dataset: read whole, squeezed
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
    rate, start, _ = time_base(table, picked, None, channel_map, n)  # no warnings unread
    if start != 0.0:
        return None
    datasets = {role: raw.values for role, raw in picked.items()}
    return Mapping(datasets, scales, float(rate), n, tuple(channels))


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


def open_mapped(path, read_options: dict | None):
    """The HDF5 record under ``read_options`` as an unchecked chunked source, or None
    when it must be read whole.

    Returns
    -------
    ArraySource or None
        Its columns the datasets (or their :class:`~forcestate.io.hdf5.DirectSpans`),
        in a :class:`~forcestate.stream.layout.ScaledColumn` unless already SI; its
        description the channels of the record read whole.  Close it with ``close()``.
    """
    from forcestate.identification import RecordSummary
    from forcestate.io.hdf5 import direct_or_dataset
    from forcestate.stream.layout import ScaledColumn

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
    stored = {role: direct_or_dataset(dataset) for role, dataset in mapping.datasets.items()}
    direct = [c for role, c in stored.items() if c is not mapping.datasets[role]]

    def close():
        for spans in direct:
            spans.close()
        handle.close()

    columns = {}
    for role, column in stored.items():
        scale, offset = mapping.scales[role]
        plain = scale == 1.0 and offset == 0.0  # as read whole: the values unchanged
        columns[role] = column if plain else ScaledColumn(column, scale, offset)
    try:
        source = ArraySource(mapping.sample_rate, **columns, name=str(path))
    except InputError:
        close()
        raise
    source.description = RecordSummary(
        source.name, source.sample_rate, source.n_samples, mapping.channels
    )
    source.close = close
    return source


def open_hdf5_record(path, read_options: dict | None = None):
    """An ``.h5``/``.hdf5`` record opened for chunked reading and checked
    (:func:`forcestate.stream.source.check_source`, ``strict`` from the options), or None
    when it must be read whole: without options, in the streaming layout
    (:func:`forcestate.stream.source.open_source`); with them, when :func:`resolve`
    maps it unread."""
    if not read_options:
        try:
            source = _open_layout(Path(path))
        except InputError:  # not the streaming layout: read it as any other record
            return None
        return _checked(source)
    source = open_mapped(path, read_options)
    return None if source is None else _checked(source, bool(read_options.get("strict", True)))


def record_source(path, read_options: dict | None = None) -> ArraySource:
    """A record of any readable format as a source for the streaming identification.

    An ``.h5``/``.hdf5``/``.zarr`` record in the streaming layout (see
    :func:`forcestate.stream.source.open_source`), read without channel options, is
    opened for chunked reading, as is an HDF5 record whose ``read_options`` map it unread
    (:func:`open_hdf5_record`); any other file is read whole by
    :func:`forcestate.io.read_recording` with ``read_options`` (channel map, channels,
    format, ...) and held in memory.  Close it with ``close()``.
    """
    path = Path(path)
    if path.suffix.lower() == ".zarr":  # no other reader reads Zarr
        return open_source(path, *zarr_options(path, read_options))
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
