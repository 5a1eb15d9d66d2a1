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


def _rate_from_attributes(attrs) -> float | None:
    for key in RATE_ATTRIBUTES:
        if key in attrs:
            return float(np.asarray(attrs[key]).reshape(-1)[0])
    for key in STEP_ATTRIBUTES:
        if key in attrs:
            step = float(np.asarray(attrs[key]).reshape(-1)[0])
            return 1.0 / step if step else float("nan")
    return None


def hdf5_table(path) -> RawTable:
    """The raw 1-D numeric datasets of an HDF5 file."""
    source = str(path)
    h5py = import_h5py(source)
    channels, scalars = [], {}
    try:
        with h5py.File(path, "r") as handle:
            file_rate = _rate_from_attributes(handle.attrs)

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
                rate = _rate_from_attributes(item.attrs)
                if rate is None and item.parent.name != "/":
                    rate = _rate_from_attributes(item.parent.attrs)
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
