"""SI columns and reader options of a streamed record (HDF5 or Zarr).

A dataset's unit and scale are read by the in-memory reader's rules
(:func:`forcestate.stream.mapped.resolve_table`); a column whose unit is not SI is read
through :class:`ScaledColumn`, which scales each span to SI as it is read.
:func:`refuse_non_finite` names the first NaN or inf a chunk pass meets (a source built
from arrays is not checked before).  :func:`zarr_options` checks the reader options
given for a Zarr record (it takes ``--channel``/``--channel-map``,
:func:`forcestate.stream.mapped.open_zarr_mapped`, ``--sample-rate`` and ``--lenient``;
``--format`` names an in-memory reader).
"""

from __future__ import annotations

import numpy as np

from forcestate.errors import InputError
from forcestate.recording import Role

# read_recording's options a Zarr record cannot take, with their command-line names
INAPPLICABLE = {"format": "--format"}
ZARR_OPTIONS = frozenset({"channels", "channel_map", "sample_rate", "strict"})  # it takes these


class ScaledColumn:
    """A stored 1-D column read in SI: ``(column[key] - offset) * scale`` as float64.

    The order of operations of the in-memory reader (:func:`forcestate.io.raw._convert`:
    the offset subtracted, then the product), so a span equals the record read whole
    bitwise.  It slices, pickles and reports ``shape``/``ndim``/``dtype`` like the column,
    so it stands in for it in a streamed source (``dask.array.from_array`` included).

    Parameters
    ----------
    column : h5py.Dataset, zarr.Array or DirectSpans
        The values as stored (in the file's unit).
    scale : float
        SI value = scale * (stored value - offset) [SI unit per file unit].
    offset : float
        Zero reading in the file's unit (0: none).
    """

    dtype = np.dtype(np.float64)
    ndim = 1

    def __init__(self, column, scale: float, offset: float = 0.0):
        self.column, self.scale, self.offset = column, float(scale), float(offset)

    shape = property(lambda self: tuple(self.column.shape))
    size = property(lambda self: int(self.column.shape[0]))

    def __len__(self) -> int:
        return int(self.column.shape[0])

    def __getitem__(self, key) -> np.ndarray:
        values = np.asarray(self.column[key], dtype=float)
        with np.errstate(over="ignore", invalid="ignore"):
            scaled = values - self.offset
            scaled *= self.scale
        return scaled


def channel_names(source) -> dict:
    """Role name -> the name of its channel in the file, as the source's description lists
    them (a role's own name when not listed), for the messages of its checks."""
    described = {channel["role"]: channel["name"] for channel in source.describe().channels}
    return {role.value: role.value for role in Role} | described


def refuse_non_finite(source, start: int, stop: int) -> None:
    """Raise the InputError of a chunk ``start:stop`` whose pass met NaN or inf, naming
    the file, the channel and the first such sample (counting from 0, as a record read
    whole is refused); when every channel is finite there, the estimate itself diverged."""
    names = channel_names(source)
    for role in ("force", "acceleration", "displacement", "velocity"):
        if role not in source.arrays:
            continue
        values = source.read(role, start, stop)
        bad = ~np.isfinite(values)
        if bad.any():
            count, nan = int(np.count_nonzero(bad)), int(np.count_nonzero(np.isnan(values)))
            raise InputError(
                f"{count} non-finite value(s) ({nan} NaN, {count - nan} inf) in samples "
                f"{start}-{stop - 1}, the first at sample {start + int(np.argmax(bad))} "
                "(counting from 0)",
                source=source.name,
                channel=names[role],
            )
    raise InputError(
        f"the state estimate is not finite in samples {start}-{stop - 1}, where every channel "
        "is: the estimator diverged (check the observer gains and the channels' units)",
        source=source.name,
    )


def zarr_options(path, read_options: dict | None) -> tuple:
    """(stated sample rate [Hz] or None, strict) of the reader options of a Zarr record.

    ``channels``/``channel_map`` are taken as given (the caller maps the record with
    them, :func:`forcestate.stream.mapped.open_zarr_mapped`).

    Raises
    ------
    InputError
        ``--format`` given (no in-memory reader reads Zarr), or an option no reader takes.
    """
    options = dict(read_options or {})
    given = [INAPPLICABLE[key] for key in INAPPLICABLE if options.get(key)]
    unknown = sorted(set(options) - {*INAPPLICABLE, *ZARR_OPTIONS})
    if given or unknown:
        names = "/".join(given + unknown)
        verb = "does" if len(given + unknown) == 1 else "do"
        raise InputError(
            "a Zarr record is read by the streaming engine only (arrays force, acceleration, "
            "displacement[, velocity], or those --channel/--channel-map name); "
            f"{names} {verb} not apply",
            source=str(path),
        )
    return options.get("sample_rate"), bool(options.get("strict", True))
