"""CSV and NPZ recordings.

CSV: a header row naming the columns, one sample per row.  Headers are plain names
(``time, force, acceleration, displacement[, velocity]``, SI) or carry units as
``name [unit]`` or ``name (unit)`` (``displacement [mm]``, ``acceleration (g)``).
Delimiters ``,``, ``;`` or tab; lines starting with ``#`` are comments.  A ``time``
column [s] (uniform, increasing) or a stated sample rate [Hz].  The numbers are parsed by
pyarrow's multi-threaded CSV reader; a file it does not take as it is (comment lines
after the header, empty or non-numeric cells, ragged rows) is read again by the standard
library's ``csv`` module, which names the cell at fault.

NPZ: arrays with the same names; a scalar ``sample_rate`` (or ``fs``) [Hz] instead of
``time``; optional 0-d string arrays ``<name>_unit`` giving a channel's unit.
"""

from __future__ import annotations

import csv
import re
import zipfile

import numpy as np

from forcestate.errors import InputError
from forcestate.io.hdf5 import text_of
from forcestate.io.npzmap import mapped_npz
from forcestate.io.raw import RawChannel, RawTable, finish
from forcestate.recording import Recording

# pyarrow's CSV parse on its own thread pool costs here (2 cores shared) 2-6x the wall and
# CPU time of one thread on a 70 MB file (1.2-2.3 s against 0.38 s wall, 0.6-1.1 against 0.18
# CPU s), the pool's start included; one thread reads 4 MiB blocks below THREADED_BYTES
THREADED_BYTES = 256 << 20
BLOCK_BYTES = 4 << 20
_HEADER = re.compile(r"^\s*(?P<name>.*?)\s*(?:[\[(](?P<unit>[^\])]*)[\])])?\s*$")
RATE_NAMES = ("sample_rate", "fs", "sampling_rate")


def split_header(cell: str) -> tuple:
    """``"displacement [mm]"`` -> ``("displacement", "mm")``; plain names get unit ``""``."""
    match = _HEADER.match(cell)
    name, unit = match.group("name"), match.group("unit")
    return (name or cell.strip()), (unit or "").strip()


def _rows(path, source: str) -> list:
    try:
        with open(path, newline="", encoding="utf-8-sig") as stream:
            text = stream.read()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(
            f"cannot read file as UTF-8 text ({exc.__class__.__name__})", source=source
        ) from None
    if "\x00" in text:
        raise InputError("is a binary file, not CSV text", source=source)
    lines = [
        line for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")
    ]
    if not lines:
        raise InputError("the file is empty", source=source)
    first = lines[0]
    delimiter = max((",", ";", "\t"), key=first.count)
    if first.count(delimiter) == 0:
        delimiter = ","
    try:
        return list(csv.reader(lines, delimiter=delimiter))
    except csv.Error as exc:
        raise InputError(f"malformed CSV: {exc}", source=source) from None


def _header_line(data: bytes) -> tuple:
    """(start, end) offsets of the header: the first line neither blank nor a ``#`` comment."""
    start = 0
    while start < len(data):
        end = data.find(b"\n", start)
        end = len(data) if end < 0 else end + 1
        line = data[start:end].strip()
        if line and not line.lstrip(b"\xef\xbb\xbf").startswith(b"#"):
            return start, end
        start = end
    return 0, -1


def _mapped(path):
    """The file mapped read-only (``mmap.mmap``), or None when it cannot be (empty, unreadable)."""
    import mmap

    try:
        with open(path, "rb") as stream:
            return mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ)
    except (OSError, ValueError):
        return None


def _column_values(column) -> np.ndarray:
    """A float64 column of pyarrow chunks as one numpy array (one copy, numpy's pages)."""
    out = np.empty(len(column))
    offset = 0
    for chunk in column.chunks:
        values = chunk.to_numpy(zero_copy_only=True)  # float64 without nulls: a view
        out[offset : offset + values.size] = values
        offset += values.size
    return out


def _arrow_table(path, source: str) -> RawTable | None:
    """The raw columns parsed by pyarrow, or None when the file needs the careful reader.

    The file is mapped, not read into a buffer (its pages come from the page cache: no
    fresh 70 MB for a 1e6-row record), and parsed in 4 MiB blocks.
    """
    data = _mapped(path)
    if data is None:
        return None
    try:
        return _parsed(data, source)
    finally:
        data.close()


def _parsed(data, source: str) -> RawTable | None:
    """:func:`_arrow_table` of the mapped file ``data``."""
    import pyarrow as pa
    from pyarrow import csv as arrow_csv

    start, end = _header_line(data)
    if end < 0 or data.find(b"\x00") >= 0 or data.find(b"#", end) >= 0:
        return None
    try:
        first = data[start:end].decode("utf-8-sig").strip()
    except UnicodeDecodeError:
        return None
    if "\r" in first:  # old Mac line ends: the careful reader splits them
        return None
    delimiter = max((",", ";", "\t"), key=first.count)
    if first.count(delimiter) == 0:
        delimiter = ","
    header = [split_header(cell) for cell in next(csv.reader([first], delimiter=delimiter))]
    if any(not name for name, _ in header):
        return None
    keys = [f"column{j}" for j in range(len(header))]
    with memoryview(data) as body:  # released before the map is closed
        try:
            table = arrow_csv.read_csv(
                pa.py_buffer(body[end:]),  # the body, without a copy
                read_options=arrow_csv.ReadOptions(
                    column_names=keys,
                    use_threads=len(data) > THREADED_BYTES,
                    block_size=BLOCK_BYTES,
                ),
                parse_options=arrow_csv.ParseOptions(delimiter=delimiter),
                convert_options=arrow_csv.ConvertOptions(
                    column_types=dict.fromkeys(keys, pa.float64()),
                    null_values=[],
                    strings_can_be_null=False,
                ),
            )
        except (pa.ArrowInvalid, pa.ArrowTypeError):
            return None
    if table.num_rows == 0:
        return None
    columns = [
        RawChannel(name, _column_values(table.column(key)), unit)
        for key, (name, unit) in zip(keys, header, strict=True)
    ]
    return RawTable(tuple(columns), source)


def csv_table(path) -> RawTable:
    """The raw columns of a CSV file (names and units from the header)."""
    source = str(path)
    fast = _arrow_table(path, source)
    if fast is not None:
        return fast
    rows = _rows(path, source)
    header = [split_header(cell) for cell in rows[0]]
    if any(not name for name, _ in header):
        raise InputError("the header has an empty column name", source=source)
    body = rows[1:]
    if not body:
        raise InputError("the file has a header but no data rows", source=source)
    width = len(header)
    for i, row in enumerate(body):
        if len(row) != width:
            raise InputError(
                f"row {i + 2} has {len(row)} cells, the header has {width}", source=source
            )
    columns = []
    for j, (name, unit) in enumerate(header):
        values = np.empty(len(body))
        for i, row in enumerate(body):
            try:
                if "_" in row[j]:  # float() takes Python's digit separators: '1_0' is 10
                    raise ValueError(row[j])
                values[i] = float(row[j])
            except ValueError:
                raise InputError(
                    f"non-numeric cell '{row[j].strip()[:20]}' in row {i + 2}",
                    source=source,
                    channel=name,
                ) from None
        columns.append(RawChannel(name, values, unit))
    return RawTable(tuple(columns), source)


def read_csv(path, **options) -> Recording:
    """Read a CSV recording (see module docstring).

    Parameters
    ----------
    path : str or Path
        The file.
    **options
        ``sample_rate`` [Hz] when the file has no time column, ``channel_map``,
        ``channels``, ``strict`` (see :func:`forcestate.io.raw.finish`).

    Returns
    -------
    Recording
    """
    return finish(csv_table(path), **options)


def npz_table(path) -> RawTable:
    """The raw arrays of an ``.npz`` file.

    Numeric arrays are channels as float64; a non-numeric one (a note, a label) is kept
    as it is stored, so a record that never picks it reads as the HDF5 and TDMS readers
    read theirs, and one that does is refused when its values are checked
    (:func:`forcestate.io.validate.finite_extremes`: "array has non-numeric dtype").
    A ``<name>_unit`` array is text (str or bytes, 0-d or one element).
    """
    source = str(path)
    try:
        arrays = mapped_npz(path)  # uncompressed members: views of the mapped file
        if arrays is None:
            with np.load(path, allow_pickle=False) as archive:
                arrays = {key: archive[key] for key in archive.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise InputError(
            f"not a readable .npz file ({exc.__class__.__name__})", source=source
        ) from None
    except NotImplementedError as exc:  # zipfile: a version or compression it cannot read
        raise InputError(f"not a readable .npz file ({exc})", source=source) from None
    except (AttributeError, TypeError):  # np.load gave one array: a .npy file renamed
        raise InputError("not an .npz archive (a single .npy array?)", source=source) from None
    units, rate = {}, None
    for key in list(arrays):
        value = arrays[key]
        if key.lower().endswith("_unit") and value.dtype.kind in "US":
            units[key[: -len("_unit")].lower()] = text_of(value)
            del arrays[key]
        elif key.lower() in RATE_NAMES:
            if value.dtype.kind not in "iuf" or value.size != 1:
                raise InputError(f"'{key}' must be a single number", source=source)
            rate = float(value.reshape(-1)[0])
            del arrays[key]
    channels = []
    for key, value in arrays.items():
        if value.dtype.kind not in "biuf":  # kept as it is: refused only if picked
            channels.append(RawChannel(key, value, units.get(key.lower(), "")))
            continue
        if value.ndim != 1 and not (value.ndim == 2 and 1 in value.shape):
            raise InputError(
                f"must be one-dimensional, got shape {value.shape}", source=source, channel=key
            )
        channels.append(
            RawChannel(key, np.asarray(value, dtype=float).reshape(-1), units.get(key.lower(), ""))
        )
    if rate is not None and rate != rate:
        raise InputError("sample_rate is NaN", source=source)
    return RawTable(tuple(channels), source, sample_rate=rate)


def read_npz(path, **options) -> Recording:
    """Read an ``.npz`` recording with arrays named like the CSV columns.

    Parameters
    ----------
    path : str or Path
        The file.
    **options
        As for :func:`read_csv`.

    Returns
    -------
    Recording
    """
    return finish(npz_table(path), **options)
