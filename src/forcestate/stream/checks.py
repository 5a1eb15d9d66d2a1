"""The checks of a record read whole, on a streamed record: same functions, same messages.

A streamed record (HDF5 or Zarr, chunk by chunk) gets the refusals and warnings of the
in-memory reader (:func:`forcestate.io.raw.assemble`) in its order, over the whole record
in O(n) time and O(span) memory:

1. each channel's values finite and below ``MAX_MAGNITUDE`` (as stored, then in SI) and
   its extremes: one pass over the record here (:func:`span_extremes`, the refusal of
   :func:`forcestate.io.validate.check_value_counts`), which also sums the SI values in
   the order :func:`numpy.mean` does (the force's mean, bitwise as read whole);
2. a time column: finite, then :func:`forcestate.io.raw.time_base` on it read in spans
   (:class:`SpanColumn`; the blocked passes of :func:`forcestate.io.validate.time_base`,
   the rates the file states compared with it);
3. :func:`forcestate.io.raw.check_channels` on the channels read in spans: constant,
   clipped (one more pass each), excitation cycles (two more over the force), the
   kinematics on the middle 2^18 samples and the magnitudes from the extremes.

The blocked passes of :mod:`forcestate.io.validate_kernels` cut a :class:`SpanColumn`
into the same 2^16-sample blocks as an array read whole, so the counts, the time base's
rate and every message equal the in-memory ones bitwise.  The cost is about three reads
of the record (five of the force) before the identification's passes.
"""

from __future__ import annotations

import numpy as np

from forcestate.io import validate
from forcestate.io.raw import check_channels
from forcestate.recording import Channel, Role
from forcestate.stream.layout import ScaledColumn

SPAN = 1 << 20  # samples a column reads at a time (8 MB of float64)


def _read(column, lo: int, hi: int) -> np.ndarray:
    """Samples lo:hi of a stored column as float64, as a streamed source reads them."""
    return np.asarray(column[lo:hi], dtype=float)


def pairwise_sum(read, n: int, limit: int | None = None) -> float:
    """sum of samples 0:n read in spans (``read(lo, hi)``), in the order of numpy's pairwise
    summation of the whole array (so ``pairwise_sum(...) / n == np.mean(whole)`` bitwise):
    numpy halves a span at a multiple of 8 until it is short; each span of at most
    ``limit`` samples (default ``SPAN``) is summed whole by numpy, in order, the record
    read once."""
    limit = SPAN if limit is None else int(limit)

    def total(lo: int, count: int) -> float:
        if count <= limit:
            return float(np.add.reduce(read(lo, lo + count)))
        half = count // 2
        half -= half % 8
        return total(lo, half) + total(lo + half, count - half)

    return total(0, int(n))


class SpanColumn:
    """A stored column read in spans, for the blocked checks of
    :mod:`forcestate.io.validate` (``read_in_spans``: they take it as it is).

    It slices (``column[lo:hi]``, read-only float64 arrays equal to the record read
    whole), indexes (``column[i]``), converts (``np.asarray``: the whole column, which
    only the median time step of at most 2^20 steps asks for) and averages
    (``np.mean(column)``, bitwise as the array read whole: :func:`pairwise_sum`).  One
    span of ``SPAN`` samples is kept, so the blocks of a pass read the column once.

    Parameters
    ----------
    column : h5py.Dataset, zarr.Array, DirectSpans or ScaledColumn
        The stored column (its values in SI).
    mean : float, optional
        Its mean when already known (:func:`span_extremes` sums it).
    extremes : tuple of float, optional
        Its (min, max) when already known (:func:`span_extremes` finds them); else
        ``min()`` / ``max()`` read the column once, in spans.
    """

    read_in_spans = True
    ndim = 1
    dtype = np.dtype(np.float64)

    def __init__(self, column, mean: float | None = None, extremes: tuple | None = None):
        self.column, self.size = column, int(column.shape[0])
        self._mean, self._extremes = mean, extremes
        self._lo, self._values = 0, np.empty(0)

    shape = property(lambda self: (self.size,))

    def __len__(self) -> int:
        return self.size

    def _span(self, lo: int, hi: int) -> np.ndarray:
        cached = self._lo + self._values.size
        if not (self._lo <= lo and hi <= cached):  # one sample before: the steps' pass
            self._lo = max(0, lo - 1)
            self._values = _read(self.column, self._lo, min(self.size, max(hi, self._lo + SPAN)))
            self._values.flags.writeable = False
        return self._values[lo - self._lo : hi - self._lo]

    def __getitem__(self, key):
        if isinstance(key, tuple) and len(key) == 1:
            key = key[0]
        if isinstance(key, slice) and key.step in (None, 1):
            lo, hi, _ = key.indices(self.size)
            return self._span(lo, max(lo, hi))
        if isinstance(key, int | np.integer):
            index = int(key) + (self.size if key < 0 else 0)
            if not 0 <= index < self.size:
                raise IndexError(f"index {int(key)} out of a column of {self.size}")
            return float(self._span(index, index + 1)[0])
        raise TypeError(f"a column read in spans takes an index or a slice, got {key!r}")

    def __array__(self, dtype=None, copy=None):
        return np.array(self._span(0, self.size), dtype=dtype)

    def _known_extremes(self) -> tuple:
        if self._extremes is None:
            low, high = np.inf, -np.inf  # NaN for an empty column, as an array's
            for lo in range(0, self.size, SPAN):
                span = self[lo : min(lo + SPAN, self.size)]
                low, high = min(low, float(span.min())), max(high, float(span.max()))
            self._extremes = (low, high) if self.size else (np.nan, np.nan)
        return self._extremes

    def min(self) -> float:
        """The least value of the column (``column.min()``)."""
        return self._known_extremes()[0]

    def max(self) -> float:
        """The largest value of the column (``column.max()``)."""
        return self._known_extremes()[1]

    def mean(self, axis=None, dtype=None, out=None, **keywords) -> float:
        """The mean of the column (``np.mean(column)``)."""
        if axis not in (None, 0) or dtype is not None or out is not None or keywords:
            raise TypeError("a column read in spans averages whole, in float64")
        if self._mean is None:
            self._mean = pairwise_sum(lambda lo, hi: self[lo:hi], self.size) / self.size
        return self._mean


class _Counts:
    """Running NaN/inf counts, first positions and extremes of a channel read in spans."""

    def __init__(self):
        self.nan = self.inf = 0
        self.where = []
        self.low, self.high = np.inf, -np.inf

    def add(self, values: np.ndarray, lo: int) -> None:
        if values.size == 0:
            return
        low, high = float(values.min()), float(values.max())  # NaN when one is
        if np.isfinite(low) and np.isfinite(high):
            self.low, self.high = min(self.low, low), max(self.high, high)
            return
        nan, inf = np.isnan(values), np.isinf(values)
        self.nan, self.inf = self.nan + int(nan.sum()), self.inf + int(inf.sum())
        if len(self.where) < 6:
            self.where += [lo + int(i) for i in np.flatnonzero(nan | inf)[:6]]
        finite = values[~(nan | inf)]
        if finite.size:
            self.low, self.high = (
                min(self.low, float(finite.min())),
                max(self.high, float(finite.max())),
            )

    def check(self, size: int, source: str, channel: str) -> tuple:
        """(min, max), or the refusal of :func:`forcestate.io.validate.finite_values`."""
        if size == 0:
            return float("nan"), float("nan")
        peak = max(abs(self.low), abs(self.high))
        validate.check_value_counts(
            size, self.nan, self.inf, self.where, peak, source=source, channel=channel
        )
        return self.low, self.high


def span_extremes(column, *, source: str, channel: str) -> tuple:
    """((min, max), mean) of a stored column in SI, refused as the record read whole is.

    One pass in spans: the values as stored are checked first (finite, below
    ``MAX_MAGNITUDE``), then in SI, as :func:`forcestate.io.raw.assemble` converts them
    (a :class:`ScaledColumn`'s scale applied here to the span read, as it reads it).

    Raises
    ------
    InputError
        :func:`forcestate.io.validate.check_value_counts`'s refusal, samples counted from
        the record's first.
    """
    scaled = isinstance(column, ScaledColumn)
    stored, si = _Counts(), _Counts()

    def read(lo: int, hi: int) -> np.ndarray:
        values = _read(column.column if scaled else column, lo, hi)
        stored.add(values, lo)
        if not scaled:
            return values
        with np.errstate(over="ignore", invalid="ignore"):  # as ScaledColumn reads it
            values = values - column.offset
            values *= column.scale
        si.add(values, lo)
        return values

    n = int(column.shape[0])
    total = pairwise_sum(read, n)
    extremes = stored.check(n, source, channel)
    if scaled:
        extremes = si.check(n, source, channel)
    return extremes, (total / n if n else float("nan"))


def check_columns(columns: dict, names: dict, source: str, *, timing, strict: bool) -> tuple:
    """The checks of a record read whole on a streamed record's SI columns, in its order.

    Parameters
    ----------
    columns : dict
        Role name -> the stored column in SI (a dataset, zarr array, DirectSpans or
        :class:`ScaledColumn`); ``"time"`` -> the time column [s] when the time base comes
        from one.
    names : dict
        Role name (and ``"time"``) -> the channel's name in the file, for the messages.
    source : str
        The record.
    timing : callable or tuple
        ``timing(time=column)`` -> (fs [Hz], start [s], warnings) of a time column read in
        spans (:func:`forcestate.io.raw.time_base`); or that tuple, known unread.
    strict : bool
        As :func:`forcestate.io.raw.assemble`: magnitudes and kinematics refuse (else warn).

    Returns
    -------
    tuple
        (fs [Hz], start [s], warnings).

    Raises
    ------
    InputError
        The in-memory reader's refusal.
    """
    roles = [role for role in Role if role.value in columns]  # a record read whole's order
    extremes, means = {}, {}
    for role in roles:
        extremes[role], means[role] = span_extremes(
            columns[role.value], source=source, channel=names[role.value]
        )
    if "time" in columns:
        span_extremes(columns["time"], source=source, channel=names["time"])
        rate, start, warnings = timing(time=SpanColumn(columns["time"]))
    else:
        rate, start, warnings = timing
    channels = {
        role: Channel(
            names[role.value],
            role,
            SpanColumn(columns[role.value], means[role], extremes[role]),
        )
        for role in roles
    }
    warnings = [*warnings, *check_channels(channels, extremes, rate, source, strict)]
    return rate, start, list(dict.fromkeys(warnings))
