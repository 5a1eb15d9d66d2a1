"""HDF5 recordings (h5py): one 1-D dataset per channel, anywhere in the file.

Channel names are dataset paths without the leading ``/`` (``"rig/force"``; the last
part alone also matches when unique).  A dataset's unit comes from its ``unit`` or
``units`` attribute; the sample rate [Hz] from a ``sample_rate`` / ``fs`` attribute (on
the dataset, its group or the file), a ``wf_increment`` / ``dt`` attribute [s], a scalar
dataset named ``sample_rate`` or ``fs``, or a ``time`` dataset [s].
"""

from __future__ import annotations

import os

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


class DirectSpans:
    """Spans of an uncompressed, native-order numeric 1-D HDF5 dataset read straight from
    the file with ``os.preadv`` into the result (no HDF5 selection, no chunk cache).

    :func:`direct_spans` gives one when the layout allows (contiguous, or chunked with
    every chunk stored and no filter, in a file without a user block), None otherwise.
    Spans equal ``dataset[start:stop]`` converted to float64.  It slices like the dataset
    (``spans[lo:hi]``, ``spans[(slice(lo, hi),)]``; ``shape``, ``dtype`` float64, ``ndim``)
    and pickles by path (the file is opened again), so it can stand in for the h5py
    dataset of a streamed record (``dask.array.from_array`` included).

    Parameters
    ----------
    path : str
        The file.
    dtype : numpy.dtype
        The dataset's stored dtype (native byte order), ``stored_dtype``.
    n_samples : int
        Its length.
    chunk : int
        Samples a stored chunk (``n_samples`` when contiguous).
    offsets : list of int
        File offset [bytes] of each chunk, in sample order.
    """

    def __init__(self, path, dtype, n_samples: int, chunk: int, offsets: list):
        self.stored_dtype, self.n_samples = np.dtype(dtype), int(n_samples)
        self.chunk = int(chunk)
        self.offsets, self.path = offsets, str(path)
        self._fd = os.open(path, os.O_RDONLY)

    shape = property(lambda self: (self.n_samples,))
    ndim = 1
    size = property(lambda self: self.n_samples)

    dtype = np.dtype(np.float64)  # of the spans read (the stored one: ``stored_dtype``)

    def __len__(self) -> int:
        return self.n_samples

    def __reduce__(self):
        arguments = (self.path, self.stored_dtype, self.n_samples, self.chunk, self.offsets)
        return (DirectSpans, arguments)

    def __getitem__(self, key) -> np.ndarray:
        if isinstance(key, tuple) and len(key) == 1:
            key = key[0]
        if not isinstance(key, slice) or key.step not in (None, 1):
            raise TypeError(f"DirectSpans takes one slice without a step, got {key!r}")
        start, stop, _ = key.indices(self.n_samples)
        return self.read(start, max(start, stop))

    def read(self, start: int, stop: int, out: np.ndarray | None = None) -> np.ndarray:
        """Samples ``start:stop`` as float64, shape (stop - start,) (into ``out`` if given)."""
        start, stop = max(int(start), 0), min(int(stop), self.n_samples)
        count = max(stop - start, 0)
        out = np.empty(count) if out is None else out[:count]
        stored = self.stored_dtype
        raw = out if stored == np.float64 else np.empty(count, stored)
        view = memoryview(raw).cast("B")
        size, done = stored.itemsize, 0
        while start < stop:
            index = start // self.chunk
            end = min(stop, (index + 1) * self.chunk)
            piece = view[done * size : (done + end - start) * size]
            where = self.offsets[index] + (start - index * self.chunk) * size
            if os.preadv(self._fd, [piece], where) != len(piece):
                raise InputError("the file ends inside a dataset (truncated?)", source=self.path)
            done, start = done + end - start, end
        if raw is not out:
            out[...] = raw
        return out

    def close(self) -> None:
        """Close the file (also when the object is collected)."""
        if getattr(self, "_fd", -1) >= 0:
            os.close(self._fd)
            self._fd = -1

    __del__ = close


def _chunk_offsets(dataset) -> list | None:
    """File offsets of every chunk of a chunked dataset in order, None when one is missing
    or filtered."""
    chunk = dataset.chunks[0]
    expected = -(-dataset.shape[0] // chunk)
    found = {}

    def note(info):
        found[info.chunk_offset[0] // chunk] = (info.byte_offset, info.filter_mask)

    if hasattr(dataset.id, "chunk_iter"):
        dataset.id.chunk_iter(note)
    elif dataset.id.get_num_chunks() <= 4096:  # get_chunk_info is linear in the chunks
        for index in range(dataset.id.get_num_chunks()):
            note(dataset.id.get_chunk_info(index))
    if len(found) != expected or any(mask for _, mask in found.values()):
        return None
    return [found[index][0] for index in range(expected)]


def direct_spans(dataset) -> DirectSpans | None:
    """A :class:`DirectSpans` of an open h5py dataset, or None when HDF5 must read it."""
    if dataset.ndim != 1 or dataset.dtype.kind not in "iuf" or not dataset.dtype.isnative:
        return None
    if dataset.file.userblock_size or dataset.is_virtual or dataset.external:
        return None
    if dataset.chunks is None:
        offset = dataset.id.get_offset()
        offsets = None if offset is None else [offset]
        chunk = max(dataset.shape[0], 1)
    elif dataset.compression or dataset.id.get_create_plist().get_nfilters():
        return None
    else:
        offsets, chunk = _chunk_offsets(dataset), dataset.chunks[0]
    if not offsets:
        return None
    return DirectSpans(dataset.file.filename, dataset.dtype, dataset.shape[0], chunk, offsets)


def direct_or_dataset(dataset):
    """The dataset's :class:`DirectSpans` when its layout allows, else the dataset itself
    (for a streamed record's source: both slice alike)."""
    spans = direct_spans(dataset)
    return dataset if spans is None else spans


def read_dataset(dataset) -> np.ndarray:
    """A 1-D (or (n, 1)/(1, n)) numeric dataset whole as float64, straight from the file
    when its layout allows (:func:`direct_spans`), else through h5py."""
    spans = direct_spans(dataset) if dataset.ndim == 1 else None
    if spans is None:
        return np.asarray(dataset[()], dtype=float).reshape(-1)
    try:
        return spans.read(0, dataset.shape[0])
    finally:
        spans.close()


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


def unit_attribute(attrs) -> str:
    """The unit a dataset or array states (its ``unit``/``units``/``unit_string``
    attribute), '' when none (SI)."""
    return next((text_of(attrs[key]) for key in UNIT_ATTRIBUTES if key in attrs), "")


def table_of_arrays(
    arrays, root_attrs, source: str, *, read=read_dataset, what: str = "datasets in the file"
) -> RawTable:
    """The raw 1-D numeric columns among a record's arrays: the rules of an HDF5 file's
    datasets, which the streamed Zarr reader shares.  A scalar (0-d) array, or a
    one-element one named as a rate (``sample_rate``, ``fs``), is no channel; any other
    one-element array is a channel of one sample.

    Parameters
    ----------
    arrays : iterable of (str, array, (attrs, str) or None)
        Each array's path, the array (h5py dataset or zarr array: ``dtype``, ``size``,
        ``shape``, ``attrs``) and its group's attributes and name when not the root.
    root_attrs : mapping
        The root's attributes (a rate there applies to every channel without its own).
    source : str
        The record, for the messages.
    read : callable
        Gives a channel's values from its array: read whole by default
        (:func:`read_dataset`); the identity keeps them unread, so the channels can be
        picked by name alone (:func:`forcestate.io.raw.pick_channels`).
    what : str
        What the record holds, for the message when none qualifies.
    """
    channels, scalars = [], {}
    file_rate = _rate_from_attributes(root_attrs, source, "/")
    for name, array, parent in arrays:
        if array.dtype.kind not in "biuf":
            continue
        key = name.rsplit("/", 1)[-1].lower()
        if array.size == 1 and (key in RATE_ATTRIBUTES or len(array.shape) == 0):
            scalars[key] = float(np.asarray(array[...]).ravel()[0])
            continue  # a 1-sample channel stays one (refused as too short, if picked)
        shape = array.shape
        if len(shape) != 1 and not (len(shape) == 2 and 1 in shape):
            continue
        rate = _rate_from_attributes(array.attrs, source, name)
        if rate is None and parent is not None:
            rate = _rate_from_attributes(parent[0], source, parent[1])
        channels.append(RawChannel(name, read(array), unit_attribute(array.attrs), rate))
    rate = file_rate
    for key in RATE_ATTRIBUTES:
        if rate is None and key in scalars:
            rate = scalars[key]
    if not channels:
        raise InputError(f"no 1-D numeric {what}", source=source)
    return RawTable(tuple(channels), source, sample_rate=rate)


def table_of(handle, source: str, read=read_dataset) -> RawTable:
    """The raw 1-D numeric datasets of an open HDF5 file, in visiting order
    (:func:`table_of_arrays`; ``read`` as there)."""
    h5py = import_h5py(source)
    datasets = []

    def visit(name, item):
        if isinstance(item, h5py.Dataset):
            parent = item.parent
            datasets.append(
                (name, item, None if parent.name == "/" else (parent.attrs, parent.name))
            )

    handle.visititems(visit)
    return table_of_arrays(datasets, handle.attrs, source, read=read)


def hdf5_table(path) -> RawTable:
    """The raw 1-D numeric datasets of an HDF5 file, read whole."""
    source = str(path)
    h5py = import_h5py(source)
    try:
        with h5py.File(path, "r") as handle:
            return table_of(handle, source)
    except OSError as exc:
        raise InputError(f"not a readable HDF5 file ({exc})", source=source) from None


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
