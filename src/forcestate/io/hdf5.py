"""HDF5 recordings (h5py): one 1-D dataset per channel, anywhere in the file.

Channel names are dataset paths without the leading ``/`` (``"rig/force"``; the last
part alone also matches when unique).  A dataset's unit comes from its ``unit`` or
``units`` attribute; the sample rate [Hz] from a ``sample_rate`` / ``fs`` attribute (on
the dataset, its group or the file), a ``wf_increment`` / ``dt`` attribute [s], a scalar
dataset named ``sample_rate`` or ``fs``, or a ``time`` dataset [s].
"""

from __future__ import annotations

import numpy as np

from forcestate.errors import InputError
from forcestate.io.raw import RawChannel, RawTable, finish
from forcestate.recording import Recording

RATE_ATTRIBUTES = ("sample_rate", "fs", "sampling_rate")
STEP_ATTRIBUTES = ("wf_increment", "dt", "increment")
UNIT_ATTRIBUTES = ("unit", "units", "unit_string")


def import_h5py(source: str):
    try:
        import h5py
    except ImportError:
        raise InputError(
            "reading HDF5 needs h5py: pip install 'forcestate[io]'", source=source
        ) from None
    return h5py


def text_of(value) -> str:
    """An HDF5 attribute as a Python string (bytes, numpy strings, 1-element arrays)."""
    if isinstance(value, np.ndarray):
        value = value.reshape(-1)[0] if value.size else ""
    if isinstance(value, bytes | np.bytes_):
        return value.decode("utf-8", errors="replace")
    return str(value)


def number_attribute(attrs, key: str, *, source: str, where: str = "") -> float:
    """A numeric attribute holding one number, else a one-line InputError."""
    value = np.asarray(attrs[key])
    named = f"attribute '{key}'" + (f" of '{where}'" if where else "")
    if value.dtype.kind not in "iuf" or value.size != 1:
        shown = text_of(attrs[key]) if value.size else "an empty array"
        raise InputError(f"{named} must be one number [Hz or s], got {shown[:40]!r}", source=source)
    return float(value.reshape(-1)[0])


def _rate_from_attributes(attrs, source: str = "", where: str = "") -> float | None:
    for key in RATE_ATTRIBUTES:
        if key in attrs:
            return number_attribute(attrs, key, source=source, where=where)
    for key in STEP_ATTRIBUTES:
        if key in attrs:
            step = number_attribute(attrs, key, source=source, where=where)
            return 1.0 / step if step else float("nan")
    return None


def streaming_layout_bytes(columns: dict, sample_rate: float) -> bytes:
    """An HDF5 file in the streaming layout (one dataset a channel, ``sample_rate`` [Hz]
    on the root) as bytes, for an atomic write."""
    import io

    h5py = import_h5py("HDF5 output")
    buffer = io.BytesIO()
    with h5py.File(buffer, "w") as handle:
        handle.attrs["sample_rate"] = float(sample_rate)
        for name, values in columns.items():
            handle.create_dataset(name, data=np.asarray(values, float))
    return buffer.getvalue()


def hdf5_table(path) -> RawTable:
    """The raw 1-D numeric datasets of an HDF5 file."""
    source = str(path)
    h5py = import_h5py(source)
    channels, scalars = [], {}
    try:
        with h5py.File(path, "r") as handle:
            file_rate = _rate_from_attributes(handle.attrs, source, "/")

            def visit(name, item):
                if not isinstance(item, h5py.Dataset) or item.dtype.kind not in "biuf":
                    return
                if item.size == 1:
                    scalars[name.rsplit("/", 1)[-1].lower()] = float(
                        np.asarray(item[()]).ravel()[0]
                    )
                    return
                shape = item.shape
                if len(shape) != 1 and not (len(shape) == 2 and 1 in shape):
                    return
                unit = next(
                    (text_of(item.attrs[k]) for k in UNIT_ATTRIBUTES if k in item.attrs), ""
                )
                rate = _rate_from_attributes(item.attrs, source, name)
                if rate is None and item.parent.name != "/":
                    rate = _rate_from_attributes(item.parent.attrs, source, item.parent.name)
                channels.append(
                    RawChannel(name, np.asarray(item[()], dtype=float).reshape(-1), unit, rate)
                )

            handle.visititems(visit)
    except OSError as exc:
        raise InputError(f"not a readable HDF5 file ({exc})", source=source) from None
    rate = file_rate
    for key in RATE_ATTRIBUTES:
        if rate is None and key in scalars:
            rate = scalars[key]
    if not channels:
        raise InputError("no 1-D numeric datasets in the file", source=source)
    return RawTable(tuple(channels), source, sample_rate=rate)


def read_hdf5(path, **options) -> Recording:
    """Read an HDF5 recording (see module docstring).

    Parameters
    ----------
    path : str or Path
        The ``.h5`` / ``.hdf5`` file.
    **options
        ``sample_rate`` [Hz], ``channel_map``, ``channels``, ``strict``
        (see :func:`forcestate.io.raw.finish`).

    Returns
    -------
    Recording
    """
    return finish(hdf5_table(path), **options)
