"""Reading recordings and writing results.

Readers return a validated :class:`~forcestate.recording.Recording` in SI units:
``read_csv``, ``read_npz``, ``read_hdf5``, ``read_mat`` (v5 and v7.3), ``read_uff``
(dataset 58) and ``read_tdms``; :func:`read_recording` picks one by extension.  Each
takes a channel map (:mod:`forcestate.io.channelmap`) and converts units to SI
(:mod:`forcestate.io.units`); :mod:`forcestate.io.validate` refuses broken data.
Writers are atomic (temporary file, then rename), so an interrupted run never leaves
a half-written result.
"""

from forcestate.io.atomic import atomic_write_text, write_csv_rows, write_json
from forcestate.io.channelmap import (
    ChannelMap,
    ChannelSpec,
    build_channel_map,
    load_channel_map,
    parse_channel_option,
)
from forcestate.io.hdf5 import read_hdf5
from forcestate.io.matlab import read_mat
from forcestate.io.provenance import file_record, sha256_of
from forcestate.io.readers import EXTENSIONS, FORMATS, read_recording
from forcestate.io.tabular import read_csv, read_npz
from forcestate.io.tdms import read_tdms
from forcestate.io.uff import read_uff, recover_rate
from forcestate.io.units import scale_to_si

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
