"""Units and reader options of a record in the streaming layout (HDF5 or Zarr).

A dataset's unit is read by the in-memory HDF5 reader's rule
(:data:`forcestate.io.hdf5.UNIT_ATTRIBUTES`, converted by
:func:`forcestate.io.units.scale_to_si`, same table and same errors); a column whose
unit is not SI is read through :class:`ScaledColumn`, which scales each span to SI as it
is read.  :func:`zarr_options` checks the reader options given for a Zarr record (it
takes ``--channel``/``--channel-map``, :func:`forcestate.stream.mapped.open_zarr_mapped`,
``--sample-rate`` and ``--lenient``; ``--format`` names an in-memory reader).
"""

from __future__ import annotations

import numpy as np

from forcestate.errors import InputError
from forcestate.io.hdf5 import unit_attribute
from forcestate.io.units import normalise_unit, scale_to_si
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


def stored_unit(column) -> str:
    """The unit a dataset states (its ``unit``/``units``/``unit_string`` attribute), ''
    when none (SI), as :func:`forcestate.io.hdf5.hdf5_table` reads it."""
    attrs = getattr(column, "attrs", None)
    return "" if attrs is None else unit_attribute(attrs)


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


def si_columns(columns: dict, datasets: dict, source: str) -> tuple:
    """The columns in SI and the description of each channel.

    Parameters
    ----------
    columns : dict
        role -> the column as read (the dataset, or its :class:`DirectSpans`).
    datasets : dict
        role -> the HDF5 dataset or Zarr array, whose attributes state its unit
        (:func:`stored_unit`).
    source : str
        The record, for the messages.

    Returns
    -------
    scaled : dict
        role -> the column, wrapped in a :class:`ScaledColumn` when its unit is not SI.
    channels : tuple of dict
        In :class:`~forcestate.recording.Role` order (as a record read whole lists them),
        each as :meth:`forcestate.recording.Channel.to_dict` writes it.

    Raises
    ------
    InputError
        An unknown unit, or one of another dimension than the channel's role (the
        in-memory reader's messages).
    """
    scaled, described = {}, {}
    for role_name, column in columns.items():
        role, unit = Role(role_name), stored_unit(datasets[role_name])
        scale = scale_to_si(unit, role, source=source, channel=role_name)
        scaled[role_name] = column if scale == 1.0 else ScaledColumn(column, scale)
        described[role_name] = {
            "name": role_name,
            "role": role.value,
            "unit_in_file": unit if normalise_unit(unit) else role.si_unit,
            "unit": role.si_unit,
            "scale_to_si": scale,
            "offset": 0.0,
        }
    channels = tuple(described[role.value] for role in Role if role.value in described)
    return scaled, channels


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


def check_stated_rate(rate: float, stated, source: str) -> None:
    """A stated sample rate must agree with the file's, as for a record read whole
    (:func:`forcestate.io.raw.assemble`: same tolerance, same message)."""
    from forcestate.io.raw import RATE_RTOL
    from forcestate.recording import check_sample_rate

    if stated is None:
        return
    stated = check_sample_rate(stated, source="--sample-rate")
    if not np.isclose(rate, stated, rtol=RATE_RTOL):
        raise InputError(
            f"the file's sample rate gives {rate:.6g} Hz but a sample rate of "
            f"{stated:.6g} Hz was stated",
            source=source,
        )
