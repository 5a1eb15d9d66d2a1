"""The force file of ``simulate --model --input``, read by the recordings' own readers.

The file is parsed by the same table reader as ``identify`` (any format; a BOM,
``force [kN]`` headers, ``;`` delimiters and comments in CSV), its force (and any
displacement) converted to SI and its time base checked by the same rules; it only
does not need a motion channel.
"""

from __future__ import annotations

import numpy as np

from forcestate.errors import InputError
from forcestate.io import validate
from forcestate.io.channelmap import ChannelSpec, build_channel_map
from forcestate.io.hdf5 import hdf5_table
from forcestate.io.matlab import mat_table
from forcestate.io.raw import _check_duplicates, _convert, _default, _find, _time_base
from forcestate.io.readers import checked_format
from forcestate.io.tabular import csv_table, npz_table
from forcestate.io.tdms import tdms_table
from forcestate.io.uff import uff_table
from forcestate.recording import Role

TABLES = {
    "csv": csv_table,
    "npz": npz_table,
    "hdf5": hdf5_table,
    "mat": mat_table,
    "uff": uff_table,
    "tdms": tdms_table,
}


def raw_table(path, format: str | None = None):
    """The raw channels of a regular file, by its extension or ``format``."""
    path, name = checked_format(path, format)
    return TABLES[name](path)


def read_force_file(
    path, *, sample_rate: float | None = None, channels=(), format: str | None = None
) -> tuple:
    """Force [N] and any displacement [m] of a record, with its sample rate.

    Parameters
    ----------
    path : str or Path
        Any recording format with a ``force`` channel and a time base (``time``
        column, the file's rate, or ``sample_rate``).
    sample_rate : float, optional
        fs [Hz] when the file has no time base (checked against it otherwise).
    channels : sequence of str
        ``ROLE=NAME[:UNIT][,KEY=VALUE]`` options, as for ``identify``.
    format : str, optional
        Overrides the extension.

    Returns
    -------
    (ndarray, float, ndarray or None)
        Force, sample rate [Hz] and the measured displacement (None when absent).
    """
    table = raw_table(path, format)
    source = table.source
    _check_duplicates(table)
    mapping = build_channel_map(None, channels, sample_rate)
    picked = {}
    for role in ("time", "force", "displacement"):
        spec = mapping.get(role) if mapping else None
        if spec is not None and spec.channel is not None:
            picked[role] = _find(table, spec.channel, role)
        elif (found := _default(table, role)) is not None:
            picked[role] = found
    if "force" not in picked:
        names = ", ".join(table.names()[:12]) or "none"
        raise InputError(f"missing column 'force'; the file has {names}", source=source)
    out = {}
    for role in ("force", "displacement"):
        if role in picked:
            spec = (mapping.get(role) if mapping else None) or ChannelSpec(role)
            out[role] = _convert(picked[role], spec, Role(role), source)[0]
    n = out["force"].size
    if "displacement" in out and out["displacement"].size != n:
        raise InputError(
            f"has {out['displacement'].size} samples but force has {n}",
            source=source,
            channel=picked["displacement"].name,
        )
    if n < 2:
        raise InputError(f"only {n} force samples", source=source)
    chosen = [picked[r] for r in ("force", "displacement") if r in picked]
    rate, _, _ = _time_base(table, chosen, picked.get("time"), mapping, n)
    validate.check_not_constant(out["force"], source=source, channel=picked["force"].name)
    return np.asarray(out["force"], float), rate, out.get("displacement")
