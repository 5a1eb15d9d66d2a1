"""Choosing a reader by file extension (or an explicit format)."""

from __future__ import annotations

from pathlib import Path

from forcestate.errors import InputError
from forcestate.io.hdf5 import read_hdf5
from forcestate.io.matlab import read_mat
from forcestate.io.tabular import read_csv, read_npz
from forcestate.io.tdms import read_tdms
from forcestate.io.uff import read_uff
from forcestate.pages import small_pages
from forcestate.recording import Recording

FORMATS = {
    "csv": read_csv,
    "npz": read_npz,
    "hdf5": read_hdf5,
    "mat": read_mat,
    "uff": read_uff,
    "tdms": read_tdms,
}
EXTENSIONS = {
    ".csv": "csv",
    ".txt": "csv",
    ".tsv": "csv",
    ".npz": "npz",
    ".h5": "hdf5",
    ".hdf5": "hdf5",
    ".hdf": "hdf5",
    ".mat": "mat",
    ".uff": "uff",
    ".unv": "uff",
    ".uf": "uff",
    ".tdms": "tdms",
}


@small_pages()  # record-sized arrays on small pages (see forcestate.pages)
def read_recording(path, *, format: str | None = None, **options) -> Recording:
    """Read a recording, choosing the reader from the file's extension.

    Parameters
    ----------
    path : str or Path
        The file.
    format : str, optional
        One of ``csv, npz, hdf5, mat, uff, tdms``, overriding the extension.
    **options
        ``sample_rate`` [Hz], ``channel_map`` (TOML path, dict or ChannelMap),
        ``channels`` (``ROLE=NAME[:UNIT]`` strings), ``strict``.

    Returns
    -------
    Recording
    """
    path, name = checked_format(path, format)
    return FORMATS[name](path, **options)


def checked_format(path, format: str | None = None) -> tuple:
    """(the checked regular file, its format name) from ``format`` or the extension."""
    from forcestate.io.files import check_input_file

    if Path(path).suffix.lower() == ".zarr" and Path(path).is_dir():
        raise InputError(
            "a Zarr record is read by the streaming engine only (identify or batch, one "
            "record at a time, with the options it supports), never whole",
            source=str(path),
        )
    path = check_input_file(path, what="recording")
    name = format or EXTENSIONS.get(path.suffix.lower())
    if name not in FORMATS:
        raise InputError(
            f"unsupported file type '{format or path.suffix}'; supported: {', '.join(EXTENSIONS)}",
            source=str(path),
        )
    return path, name
