"""The arrays of an uncompressed ``.npz`` archive mapped from the file, without copies.

``numpy.load`` reads each member of an archive through :mod:`zipfile` into a new array
(a copy from the page cache, and the CRC computed in the same pass): 2.2 s of CPU for a
0.32 GB record of 1e7 samples here.  ``numpy.savez`` stores its members uncompressed,
each a plain ``.npy`` file inside the zip, so every array can instead be a read-only view
of a memory map of the file: the ``.npy`` header is read with
:func:`numpy.lib.format.read_array_header_1_0` (or ``_2_0``) at the member's data offset
(the local zip header's length fields), and only the pages used are read.  A compressed or
encrypted member, or anything unexpected, returns None and the caller uses ``numpy.load``.
Not checked here: the zip's CRC (as for a ``.npy`` file, a flipped bit is not noticed).
"""

from __future__ import annotations

import mmap
import struct
import zipfile

import numpy as np

_LOCAL_HEADER = struct.Struct("<IHHHHHIIIHH")  # zip local file header, 30 bytes
_LOCAL_SIGNATURE = 0x04034B50


def _member_offset(handle, info: zipfile.ZipInfo) -> int | None:
    """Offset of a stored member's data in the file, or None when it is not stored plain."""
    if info.compress_type != zipfile.ZIP_STORED or info.flag_bits & 0x1:
        return None
    handle.seek(info.header_offset)
    header = handle.read(_LOCAL_HEADER.size)
    if len(header) != _LOCAL_HEADER.size:  # a truncated archive: numpy.load names it
        return None
    fields = _LOCAL_HEADER.unpack(header)
    if fields[0] != _LOCAL_SIGNATURE:
        return None
    return info.header_offset + _LOCAL_HEADER.size + fields[9] + fields[10]


def _array_at(handle, offset: int, size: int) -> np.ndarray | None:
    """The ``.npy`` array stored at ``offset`` (``size`` bytes), as a view of its own map.

    Each member has its own mapping (from the page boundary below its data), so the pages
    of a member that is no longer used (the time column, once checked) are released.
    """
    fmt = np.lib.format
    handle.seek(offset)
    version = fmt.read_magic(handle)
    if version == (1, 0):
        shape, fortran, dtype = fmt.read_array_header_1_0(handle)
    elif version in ((2, 0), (3, 0)):
        shape, fortran, dtype = fmt.read_array_header_2_0(handle)
    else:
        return None
    if dtype.hasobject:
        return None
    start = handle.tell()
    count = int(np.prod(shape, dtype=np.int64))
    if start + count * dtype.itemsize > offset + size:
        return None
    if count == 0:
        return np.empty(shape, dtype=dtype)
    base = start - start % mmap.ALLOCATIONGRANULARITY
    length = start - base + count * dtype.itemsize
    buffer = mmap.mmap(handle.fileno(), length, access=mmap.ACCESS_READ, offset=base)
    flat = np.frombuffer(buffer, dtype=dtype, count=count, offset=start - base)
    return flat.reshape(shape, order="F" if fortran else "C")


def mapped_npz(path) -> dict | None:
    """``{name: read-only array}`` of an uncompressed ``.npz``, or None to fall back.

    Parameters
    ----------
    path : str or Path
        The archive.

    Returns
    -------
    dict of str to ndarray, or None
        Arrays named as ``numpy.load`` names them (without ``.npy``); None when a member is
        compressed, encrypted, not an ``.npy`` file or of an object dtype.
    """
    with open(path, "rb") as handle:
        try:
            with zipfile.ZipFile(handle) as archive:
                members = archive.infolist()
        except (zipfile.BadZipFile, OSError, ValueError, NotImplementedError):
            return None  # NotImplementedError: a zip feature or version zipfile lacks
        if not members or any(not m.filename.endswith(".npy") for m in members):
            return None
        arrays = {}
        for info in members:
            offset = _member_offset(handle, info)
            array = None if offset is None else _safe_array(handle, offset, info)
            if array is None:
                return None
            arrays[info.filename[: -len(".npy")]] = array
    return arrays


def _safe_array(handle, offset: int, info: zipfile.ZipInfo):
    try:
        return _array_at(handle, offset, info.file_size)
    except (ValueError, OSError, struct.error):  # a header numpy does not take, or no map
        return None
