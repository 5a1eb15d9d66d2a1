"""MATLAB ``.mat`` recordings: v4/v5/v7 via scipy.io, v7.3 (HDF5) via h5py.

Numeric vector variables are channels; fields of a struct are named
``struct.field``.  A scalar ``sample_rate`` / ``fs`` [Hz] or a ``time`` vector [s]
gives the time base; a char variable ``<name>_unit`` gives a channel's unit.
"""

from __future__ import annotations

import numpy as np

from forcestate.errors import InputError
from forcestate.io.hdf5 import import_h5py
from forcestate.io.raw import RawChannel, RawTable, finish
from forcestate.recording import Recording

RATE_NAMES = ("sample_rate", "fs", "sampling_rate")


def _collect(name: str, value, vectors: dict, scalars: dict, texts: dict) -> None:
    if isinstance(value, dict):
        for key, item in value.items():
            _collect(f"{name}.{key}" if name else key, item, vectors, scalars, texts)
        return
    if isinstance(value, str):
        texts[name] = value
        return
    array = np.asarray(value)
    if array.dtype.kind not in "biuf":
        return
    if array.size == 1:
        scalars[name] = float(array.reshape(-1)[0])
    elif array.ndim == 1 or (array.ndim == 2 and 1 in array.shape):
        vectors[name] = array.astype(float).reshape(-1)


def _table(source: str, vectors: dict, scalars: dict, texts: dict) -> RawTable:
    if not vectors:
        raise InputError("no numeric vector variables in the file", source=source)
    units = {
        key[: -len("_unit")].lower(): text
        for key, text in texts.items()
        if key.lower().endswith("_unit")
    }
    rate = next((scalars[k] for k in scalars if k.rsplit(".", 1)[-1].lower() in RATE_NAMES), None)
    channels = tuple(
        RawChannel(name, values, units.get(name.lower(), "")) for name, values in vectors.items()
    )
    return RawTable(channels, source, sample_rate=rate)


def _v73_table(path, source: str) -> RawTable:
    h5py = import_h5py(source)
    vectors, scalars, texts = {}, {}, {}
    try:
        with h5py.File(path, "r") as handle:

            def visit(name, item):
                if name.startswith("#") or not isinstance(item, h5py.Dataset):
                    return
                label = name.replace("/", ".")
                kind = item.attrs.get("MATLAB_class", b"")
                kind = kind.decode() if isinstance(kind, bytes) else str(kind)
                if kind == "char":
                    codes = np.asarray(item[()]).reshape(-1)
                    texts[label] = "".join(chr(int(c)) for c in codes)
                elif item.dtype.kind in "biuf":
                    _collect(label, np.asarray(item[()]), vectors, scalars, texts)

            handle.visititems(visit)
    except OSError as exc:
        raise InputError(f"not a readable MAT v7.3 file ({exc})", source=source) from None
    return _table(source, vectors, scalars, texts)


def mat_table(path) -> RawTable:
    """The raw variables of a ``.mat`` file (any version)."""
    source = str(path)
    from scipy import io as sio

    try:
        data = sio.loadmat(path, simplify_cells=True)
    except NotImplementedError:
        return _v73_table(path, source)
    # scipy's reader fails on corrupt files with many types (UnboundLocalError: scipy 1.17's
    # _read_sub_array on a damaged element tag); each is this file's fault, said in one line
    except (
        OSError,
        ValueError,
        TypeError,
        EOFError,
        IndexError,
        UnboundLocalError,
        sio.matlab.MatReadError,
    ) as exc:
        with open(path, "rb") as stream:
            header = stream.read(128)
        if b"MATLAB 7.3" in header:
            return _v73_table(path, source)
        raise InputError(
            f"not a readable MAT file ({exc.__class__.__name__}: {str(exc)[:80]})", source=source
        ) from None
    vectors, scalars, texts = {}, {}, {}
    for key, value in data.items():
        if not key.startswith("__"):
            _collect(key, value, vectors, scalars, texts)
    return _table(source, vectors, scalars, texts)


def read_mat(path, **options) -> Recording:
    """Read a MATLAB recording (see module docstring).

    Parameters
    ----------
    path : str or Path
        The ``.mat`` file, v5 or v7.3.
    **options
        ``sample_rate`` [Hz], ``channel_map``, ``channels``, ``strict``
        (see :func:`forcestate.io.raw.finish`).

    Returns
    -------
    Recording
    """
    return finish(mat_table(path), **options)
