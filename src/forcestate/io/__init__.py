"""Reading recordings and writing results.

Readers return a validated :class:`~forcestate.recording.Recording` in SI units:
``read_csv``, ``read_npz``, ``read_hdf5``, ``read_mat`` (v5 and v7.3), ``read_uff``
(dataset 58) and ``read_tdms``; :func:`read_recording` picks one by extension.  Each
takes a channel map (:mod:`forcestate.io.channelmap`) and converts units to SI
(:mod:`forcestate.io.units`); :mod:`forcestate.io.validate` refuses broken data.
Writers are atomic (temporary file, then rename), so an interrupted run never leaves
a half-written result.

The names below are imported from their modules on first use (PEP 562), so the
command line's parser, which imports :mod:`forcestate.io.options`, loads no reader
(nor numpy) until a command reads a file.
"""

from __future__ import annotations

import importlib

_HOME = {
    "EXTENSIONS": "forcestate.io.readers",
    "FORMATS": "forcestate.io.readers",
    "ChannelMap": "forcestate.io.channelmap",
    "ChannelSpec": "forcestate.io.channelmap",
    "atomic_write_text": "forcestate.io.atomic",
    "build_channel_map": "forcestate.io.channelmap",
    "file_record": "forcestate.io.provenance",
    "load_channel_map": "forcestate.io.channelmap",
    "parse_channel_option": "forcestate.io.channelmap",
    "read_csv": "forcestate.io.tabular",
    "read_hdf5": "forcestate.io.hdf5",
    "read_mat": "forcestate.io.matlab",
    "read_npz": "forcestate.io.tabular",
    "read_recording": "forcestate.io.readers",
    "read_tdms": "forcestate.io.tdms",
    "read_uff": "forcestate.io.uff",
    "recover_rate": "forcestate.io.uff",
    "scale_to_si": "forcestate.io.units",
    "sha256_of": "forcestate.io.provenance",
    "write_csv_rows": "forcestate.io.atomic",
    "write_json": "forcestate.io.atomic",
}

__all__ = [
    "EXTENSIONS",
    "FORMATS",
    "ChannelMap",
    "ChannelSpec",
    "atomic_write_text",
    "build_channel_map",
    "file_record",
    "load_channel_map",
    "parse_channel_option",
    "read_csv",
    "read_hdf5",
    "read_mat",
    "read_npz",
    "read_recording",
    "read_tdms",
    "read_uff",
    "recover_rate",
    "scale_to_si",
    "sha256_of",
    "write_csv_rows",
    "write_json",
]


def __getattr__(name: str):
    """The public name ``name``, imported from its module on first use."""
    home = _HOME.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(home), name)
    globals()[name] = value
    return value


def __dir__() -> list:
    return sorted({*globals(), *_HOME})
