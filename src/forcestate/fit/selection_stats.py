"""The term selection on mergeable per-chunk statistics (``terms="auto"`` streamed).

The in-memory selection (:func:`forcestate.fit.selection.select_terms`) reads its rows
four times: the plain library's residual (its autocorrelation time tau and RMS sigma),
the breakaway rows of the sticks, the median position of the rows (the halves), and the
per-cell cross products of the library columns, the target, the extra column and the
mass-error force (:mod:`forcestate.fit.blockstats`).  Everything after that, the BIC
search and the relevance rule, runs on the per-cell products alone.  Here the same
quantities are formed chunk by chunk, in two passes over the record:

1. per chunk: the used rows as runs (positions), the Gram matrix of the plain library,
   the extra column and the target (the plain fit), and the candidate sticks
   (:mod:`forcestate.fit.selection_sticks`, the rule of
   :func:`forcestate.fit.linear.breakaway_samples` with the run and its look-ahead
   carried across chunk boundaries);
2. per chunk, at the plain fit: the residual's lagged sums up to ``DIRECT_LAGS``
   (:class:`LagSums`, merged with the few rows either side of a boundary) and the
   cross products of the rows in each cell, the cell of a row known from its rank.

The breakaway rows (a few per stick) are added to their cells at the end, and the
search is :func:`forcestate.fit.selection.search_terms`, the in-memory code.  A term at a
new shape value (k_db at some x_db) costs one more pass: its products with the base
columns and the other new columns, cell by cell (:class:`_PassStats`, as the in-memory
``ColumnStats.prepare``).

Agreement with the in-memory selection
--------------------------------------
Every product equals the in-memory one up to the order of the sums (about 1e-15
relative).  With shape-free candidates every number of the selection then agrees to
1e-9 relative, but ``cv_gain`` (1 - the ratio of two cross-validated errors, ~1e-3 to
1e-5), which carries that rounding amplified by the cancellation (~1e-14 absolute).  A
searched shape value is the argmin of a flat RSS found by Brent: a relative rounding
eps of the RSS moves it by about sqrt(eps), so shape values agree to ~1e-7 and what
depends on them (cv_gain to ~1e-11 absolute) accordingly; the chosen terms are the same.

A shape value given (``shape``) is held in every column and never searched: the
candidates' numbers then agree as shape-free ones do (what the CLI's streamed
``--terms auto`` needs, :mod:`forcestate.stream.autoselect`).

Limits (refused with one line): the residual's autocorrelation sequence must end within
``STREAM_LAGS`` lags (in memory every lag is summed by FFT); memory terms are never
candidates on one record.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from itertools import pairwise

import numpy as np

from forcestate.errors import InputError
from forcestate.fit.blockstats import Blocks, ColumnStats, rss, solve
from forcestate.fit.relevance import DEFAULT_MIN_EFFECT, Rows
from forcestate.fit.scorer import (
    DIRECT_LAGS,
    EXTRA,
    MASS,
    TARGET,
    _Scorer,
    time_from_autocovariance,
)
from forcestate.fit.selection import PAIR, _checked_library, search_terms
from forcestate.fit.selection_result import Selection
from forcestate.fit.selection_sticks import (
    _candidate_sticks,
    _Sticks,
    _StickScanner,
    _weighted_sticks,
)
from forcestate.fit.separable import ShapeRange
from forcestate.terms import StateData, design_matrix, get_term, shape_names

__all__ = ["LagSums", "SelectionChunk", "select_from_chunks"]

STREAM_LAGS = 2048  # autocovariances summed streamed (in memory: every lag, past 64 by FFT)


@dataclass(frozen=True)
class SelectionChunk:
    """Consecutive samples of one record, as the selection reads them.

    Attributes
    ----------
    first : int
        Sample position of the chunk's first sample in the record.
    displacement, velocity : ndarray, shape (L,)
        Estimated states [m], [m/s].
    target : ndarray, shape (L,)
        Fitted force [N] (F_T for a given mass, F with the mass fitted).
    used : ndarray of bool, shape (L,)
        The samples the fit uses.
    extra : ndarray, shape (L,), optional
        The always-present column (the acceleration [m/s^2], mass fitted).
    mass_force : ndarray, shape (L,), optional
        dM x'' [N], the force of the stated mass uncertainty (a given mass).
    """

    first: int
    displacement: np.ndarray
    velocity: np.ndarray
    target: np.ndarray
    used: np.ndarray
    extra: np.ndarray | None = None
    mass_force: np.ndarray | None = None


@dataclass(frozen=True)
class LagSums:
    """Lagged sums of a series, mergeable across consecutive pieces.

    Attributes
    ----------
    n : int
        Rows.
    lagged : ndarray, shape (lags,)
        sum_i r_i r_(i+k) over the pairs inside the rows, k = 0 .. lags - 1.
    head, tail : ndarray
        The first and the last (up to ``lags - 1``) values.
    total : float
        sum_i r_i.
    """

    n: int
    lagged: np.ndarray
    head: np.ndarray
    tail: np.ndarray
    total: float

    @classmethod
    def of(cls, r: np.ndarray, lags: int = STREAM_LAGS) -> LagSums:
        """The sums of one piece ``r`` (dot products on a short piece, else one FFT)."""
        r = np.asarray(r, float)
        n = r.size
        lagged = np.zeros(lags)
        if n <= DIRECT_LAGS:
            for k in range(n):
                lagged[k] = np.dot(r[: n - k], r[k:])
        else:
            size = 1 << int(np.ceil(np.log2(n + lags)))
            spectrum = np.fft.rfft(r, n=size)
            within = min(lags, n)
            lagged[:within] = np.fft.irfft(spectrum * np.conj(spectrum), n=size)[:within]
        keep = lags - 1
        return cls(n, lagged, r[:keep].copy(), r[max(n - keep, 0) :].copy(), float(r.sum()))

    def merged(self, after: LagSums) -> LagSums:
        """The sums of this piece followed by ``after``."""
        lags, keep = self.lagged.size, self.lagged.size - 1
        lagged = self.lagged + after.lagged
        u, h = self.tail, after.head
        if u.size and h.size:  # pairs across the boundary: lag k is correlate(...)[k - 1]
            across = np.correlate(h, u, mode="full")[: lags - 1]
            lagged[1 : 1 + across.size] += across
        head = np.concatenate([self.head, after.head])[:keep]
        tail = np.concatenate([self.tail, after.tail])
        return LagSums(
            self.n + after.n,
            lagged,
            head,
            tail[max(tail.size - keep, 0) :],
            self.total + after.total,
        )

    def autocovariance(self) -> np.ndarray:
        """sum_i (r_i - m)(r_(i+k) - m) / n, m the mean, k < min(lags, n)."""
        n, lags = self.n, min(self.lagged.size, self.n)
        mean = self.total / max(n, 1)
        k = np.arange(lags)
        head_sum = np.r_[0.0, np.cumsum(self.head)][np.minimum(k, self.head.size)]
        tail_sum = np.r_[0.0, np.cumsum(self.tail[::-1])][np.minimum(k, self.tail.size)]
        # sum_{i<n-k} r_i = total - (last k); sum_{i>=k} r_i = total - (first k)
        outer = (self.total - tail_sum) + (self.total - head_sum)
        return (self.lagged[:lags] - mean * outer + (n - k) * mean * mean) / n


class _UsedRuns:
    """The used samples of a record as runs [start, stop) of positions, kept exactly."""

    def __init__(self):
        self.starts, self.stops = [], []

    def add(self, used: np.ndarray, first: int) -> None:
        edges = np.diff(np.concatenate([[0], used.astype(np.int8), [0]]))
        starts = np.flatnonzero(edges == 1) + first
        stops = np.flatnonzero(edges == -1) + first
        for start, stop in zip(starts.tolist(), stops.tolist(), strict=True):
            if self.stops and self.stops[-1] == start:  # a run through the boundary
                self.stops[-1] = stop
            else:
                self.starts.append(start)
                self.stops.append(stop)

    def freeze(self) -> None:
        self.starts = np.asarray(self.starts, np.int64)
        self.stops = np.asarray(self.stops, np.int64)
        self.before = np.r_[0, np.cumsum(self.stops - self.starts)]  # used rows before a run

    @property
    def count(self) -> int:
        return int(self.before[-1])

    def at_most(self, position) -> np.ndarray:
        """Used samples at positions <= ``position`` (array-like)."""
        position = np.asarray(position, np.int64)
        run = np.searchsorted(self.starts, position, side="right") - 1
        safe = np.maximum(run, 0)
        inside = np.minimum(position - self.starts[safe] + 1, self.stops[safe] - self.starts[safe])
        return np.where(run >= 0, self.before[safe] + inside, 0)


def _columns(chunk: SelectionChunk, names, sample_rate) -> tuple:
    """The used rows' columns [library, extra, target(, mass)] and their positions."""
    used = np.asarray(chunk.used, bool)
    state = StateData(
        np.asarray(chunk.displacement, float)[used],
        np.asarray(chunk.velocity, float)[used],
        sample_rate,
    )
    parts = [design_matrix(names, state, {}) if names else np.empty((state.velocity.size, 0))]
    if chunk.extra is not None:
        parts.append(np.asarray(chunk.extra, float)[used][:, None])
    parts.append(np.asarray(chunk.target, float)[used][:, None])
    return parts, np.flatnonzero(used) + chunk.first


def _cell_products(cells: np.ndarray, blocks: Blocks, ranks: np.ndarray, rows: np.ndarray):
    """Add each cell's rows^T rows to ``cells`` (rows in rank order)."""
    if ranks.size == 0:
        return
    cell = np.searchsorted(blocks.starts, ranks, side="right") - 1
    cuts = np.r_[0, np.flatnonzero(np.diff(cell)) + 1, cell.size]
    for s, e in pairwise(cuts.tolist()):
        piece = rows[s:e]
        cells[cell[s]] += piece.T @ piece


def select_from_chunks(
    chunks: Callable[[], Iterable[SelectionChunk]],
    *,
    sample_rate: float,
    library: Sequence[str],
    velocity_scale: float | None,
    ranges: Mapping[str, ShapeRange] | None = None,
    shape: Mapping[str, float] | None = None,
    min_effect: float = DEFAULT_MIN_EFFECT,
) -> Selection:
    """The selection of :func:`forcestate.fit.auto_terms.select_on_rows` (equation
    objective) from two passes over a record's chunks, and one more per shape value the
    search tries (module docstring).

    Parameters
    ----------
    chunks : callable
        ``chunks()`` gives the record's :class:`SelectionChunk` in record order; it is
        called once per pass.  Every chunk has ``extra`` (mass fitted) or not alike,
        and ``mass_force`` alike.
    sample_rate : float
        fs [Hz].
    library : sequence of str
        Candidate terms (no memory term).
    velocity_scale : float or None
        The stick scale [m/s] (:func:`forcestate.fit.selection.stick_velocity_scale`);
        None: no breakaway rows.
    ranges : mapping of str to ShapeRange, optional
        Search range of every shape parameter the library needs (as in memory:
        :func:`forcestate.fit.problem.shape_ranges`).
    shape : mapping of str to float, optional
        Shape values given: held in every column, never searched (no range needed).
    min_effect : float
        Floor of a term's unique force, fraction of the RMS transmitted force.

    Returns
    -------
    Selection
        The in-memory selection's result (to the order of the sums).
    """
    library = _checked_library(library, False)
    fixed_shape = dict(shape or {})
    ranges = _start_ranges(library, ranges, fixed_shape)
    every_plain = tuple(n for n in library if not get_term(n).shape)
    plain = tuple(n for n in every_plain if n not in PAIR)
    fit = _plain_fit(chunks, sample_rate, every_plain, plain, velocity_scale)  # pass 1
    sticks = _candidate_sticks(fit, plain, sample_rate, fixed_shape)
    n_rows = fit.n_used + sticks.positions.size
    blocks = Blocks.split(n_rows, _first_half(fit.runs, sticks.positions, n_rows))
    cells, lags = _residual_pass(chunks, sample_rate, every_plain, fit, sticks, blocks)  # pass 2
    tau = _residual_time(lags, fit.n_used)
    n_bic, path, stick_base, weight = _weighted_sticks(sticks, fit, every_plain, plain, tau, lags)
    if sticks.stacked:
        _cell_products(cells, blocks, sticks.ranks, stick_base)
    reader = _ShapePass(
        chunks,
        sample_rate,
        fixed_shape,
        every_plain,
        rows=(fit.runs, sticks.positions, sticks.ranks),
        stick=(sticks.build, weight) if sticks.stacked else None,
        has_mass=fit.has_mass,
    )
    reader.stick_base = stick_base
    scorer = _chunked_scorer(blocks, cells, reader, fit, sticks.stacked, ranges, library)
    rows = Rows(None, np.empty(0) if fit.has_mass else None, min_effect, fit.has_extra)
    return search_terms(scorer, library, n_bic, tau, rows, path)


def _start_ranges(library, ranges, fixed_shape) -> dict:
    """The search ranges on the in-memory selection's coarser start grid (every other
    point); one line naming the shape parameters with neither a range nor a value."""
    ranges = {
        k: ShapeRange(v.lower, v.upper, v.grid[::2], v.log_scale) for k, v in (ranges or {}).items()
    }
    missing = [n for n in shape_names(library) if n not in ranges and n not in fixed_shape]
    if missing:
        raise InputError(f"term selection needs a search range of {', '.join(missing)}")
    return ranges


@dataclass(frozen=True)
class _PlainFit:
    """What pass 1 gives (:func:`_plain_fit`).

    Attributes
    ----------
    runs : _UsedRuns
        The used samples, frozen.
    scanner : _StickScanner
        The candidate sticks, every chunk fed.
    has_extra, has_mass : bool
        Whether the chunks carry the extra column (mass fitted) and the mass-error force.
    n_used : int
        Used samples.
    coefficients : ndarray, shape (n_plain + has_extra,)
        The plain fit over every shape-free column (then the extra one); zero for a pair's
        columns, which the plain library leaves out.
    rss : float
        Its residual sum of squares [N^2].
    """

    runs: _UsedRuns
    scanner: _StickScanner
    has_extra: bool
    has_mass: bool
    n_used: int
    coefficients: np.ndarray
    rss: float


def _plain_fit(chunks, sample_rate, every_plain, plain, velocity_scale) -> _PlainFit:
    """Pass 1: the used runs, the candidate sticks and the Gram matrix of the columns
    [every shape-free, extra, target], then the plain library's fit from it.  One line
    when the record has no sample or no fitted sample."""
    runs, scanner = _UsedRuns(), _StickScanner(velocity_scale)
    gram, has_extra, has_mass = None, None, None
    for chunk in chunks():
        has_extra = chunk.extra is not None
        has_mass = chunk.mass_force is not None and not has_extra
        runs.add(np.asarray(chunk.used, bool), chunk.first)
        scanner.feed(chunk)
        parts, _ = _columns(chunk, every_plain, sample_rate)
        rows = np.hstack(parts)
        gram = rows.T @ rows if gram is None else gram + rows.T @ rows
    if gram is None:
        raise InputError("term selection needs samples; the record has none")
    runs.freeze()
    n_used = runs.count
    if n_used == 0:
        raise InputError("term selection found no fitted samples")
    p = len(every_plain)
    index = [every_plain.index(name) for name in plain] + ([p] if has_extra else [])
    k_fit = p + int(has_extra)  # the target's column follows
    coefficients = np.zeros(k_fit)
    if index:
        fitted, _ = solve(gram[np.ix_(index, index)], gram[index, k_fit], float(n_used))
        coefficients[index] = fitted
    plain_rss = rss(gram[:k_fit, :k_fit], gram[:k_fit, k_fit], gram[k_fit, k_fit], coefficients)
    return _PlainFit(runs, scanner, has_extra, has_mass, n_used, coefficients, plain_rss)


def _ranks(runs: _UsedRuns, sticks: np.ndarray, first: int, positions: np.ndarray):
    """The ranks among all the rows (used and breakaway, in position order) of a chunk's
    used rows at ``positions``, the chunk starting at sample ``first``."""
    before = int(runs.at_most(first - 1)) if first > 0 else 0
    return before + np.arange(positions.size) + np.searchsorted(sticks, positions)


def _residual_pass(chunks, sample_rate, every_plain, fit: _PlainFit, sticks: _Sticks, blocks):
    """Pass 2, at the plain fit: the residual's :class:`LagSums` and each cell's products of
    the used rows' columns [every shape-free, extra, target(, mass)], shape
    (n_cells, width, width) (the breakaway rows not yet added)."""
    p = len(every_plain)
    coefficients = fit.coefficients
    width = coefficients.size + 1 + int(fit.has_mass)
    cells = np.zeros((blocks.n_cells, width, width))
    lags = None
    for chunk in chunks():
        parts, positions = _columns(chunk, every_plain, sample_rate)
        residual = parts[-1][:, 0] - parts[0] @ coefficients[:p]  # as plain_residual
        if fit.has_extra:
            residual = residual - coefficients[-1] * parts[1][:, 0]
        piece = LagSums.of(residual)
        lags = piece if lags is None else lags.merged(piece)
        if fit.has_mass:
            parts.append(np.asarray(chunk.mass_force, float)[np.asarray(chunk.used, bool)][:, None])
        ranks = _ranks(fit.runs, sticks.positions, chunk.first, positions)
        _cell_products(cells, blocks, ranks, np.hstack(parts))
    return cells, lags


def _residual_time(lags: LagSums, n_used: int) -> float:
    """The plain residual's autocorrelation time tau [samples]; one line when its
    autocorrelation runs past the lags summed."""
    tau = time_from_autocovariance(lags.autocovariance(), n_used)
    if tau is None:
        raise InputError(
            f"the residual's autocorrelation runs past {STREAM_LAGS} lags, which streamed "
            "term selection does not sum; select in memory"
        )
    return tau


def _chunked_scorer(blocks, cells, reader, fit: _PlainFit, stacked, ranges, library) -> _Scorer:
    """The in-memory search's scorer on the cells' products, a shape column's products
    read by one more pass (``reader``)."""
    every_plain = reader.every_plain
    keys = [(name, ()) for name in every_plain]
    keys += [EXTRA] if fit.has_extra else []
    keys += [TARGET] + ([MASS] if fit.has_mass else [])
    stats = _PassStats.of_cells(blocks, keys, cells)
    stats.reader = reader
    stats.chunked = True
    scorer = _Scorer.of_stats(stats, has_extra=fit.has_extra, ranges=ranges, library=library)
    if stacked:
        scorer.open_below = {"v_s"}
    scorer.held = {k: float(v) for k, v in reader.fixed_shape.items()}
    return scorer


class _ShapePass:
    """One pass over the chunks for the products of shape columns (a term at a value)."""

    def __init__(self, chunks, sample_rate, fixed_shape, every_plain, *, rows, stick, has_mass):
        self.chunks, self.sample_rate, self.fixed_shape = chunks, sample_rate, fixed_shape
        self.every_plain, self.stick, self.has_mass = every_plain, stick, has_mass
        self.runs, self.sticks, self.stick_rank = rows
        self.stick_base = None  # the breakaway rows' base columns, weighted

    def products(self, blocks: Blocks, new, pairs) -> tuple:
        """Per-cell (key -> products with the base columns, pair -> products)."""
        built = list(dict.fromkeys([*new, *(k for pair in pairs for k in pair)]))
        crossed, summed = {}, {pair: np.zeros(blocks.n_cells) for pair in pairs}
        for chunk in self.chunks():
            parts, positions = _columns(chunk, self.every_plain, self.sample_rate)
            if self.has_mass:
                used = np.asarray(chunk.used, bool)
                parts.append(np.asarray(chunk.mass_force, float)[used][:, None])
            base = np.hstack(parts)
            used = np.asarray(chunk.used, bool)
            state = StateData(
                np.asarray(chunk.displacement, float)[used],
                np.asarray(chunk.velocity, float)[used],
                self.sample_rate,
            )
            columns = {
                key: design_matrix((key[0],), state, {**dict(key[1]), **self.fixed_shape})[:, 0]
                for key in built
            }
            ranks = _ranks(self.runs, self.sticks, chunk.first, positions)
            self._add(blocks, ranks, base, columns, new, pairs, crossed, summed)
        if self.stick is not None:
            build_stick, weight = self.stick
            columns = {
                key: weight * build_stick((key[0],), {**dict(key[1]), **self.fixed_shape})[:, 0]
                for key in built
            }
            self._add(
                blocks, self.stick_rank, self.stick_base, columns, new, pairs, crossed, summed
            )
        return crossed, summed

    @staticmethod
    def _add(blocks, ranks, base, columns, new, pairs, crossed, summed) -> None:
        if ranks.size == 0:
            return
        cell = np.searchsorted(blocks.starts, ranks, side="right") - 1
        cuts = np.r_[0, np.flatnonzero(np.diff(cell)) + 1, cell.size]
        for key in new:
            if key not in crossed:
                crossed[key] = np.zeros((blocks.n_cells, base.shape[1]))
        for s, e in pairwise(cuts.tolist()):
            c = cell[s]
            for key in new:
                crossed[key][c] += columns[key][s:e] @ base[s:e]
            for a, b in pairs:
                summed[(a, b)][c] += np.dot(columns[a][s:e], columns[b][s:e])


class _PassStats(ColumnStats):
    """:class:`ColumnStats` whose shape columns come from a pass over the chunks."""

    reader: _ShapePass

    def prepare(self, groups) -> None:
        new, pairs = self._unknown(groups)
        if not new and not pairs:
            return
        crossed, summed = self.reader.products(self.blocks, new, pairs)
        self.passes += 1
        self._with_base.update(crossed)
        self._pairs.update({frozenset(pair): value for pair, value in summed.items()})


def _first_half(runs: _UsedRuns, sticks: np.ndarray, n_rows: int) -> int:
    """Rows at positions <= the median position of the used and breakaway rows
    (:func:`forcestate.fit.relevance.halves_of` on one record; half 0 comes first)."""

    def at_most(position):
        return int(runs.at_most(position)) + int(np.searchsorted(sticks, position, side="right"))

    def kth(k):  # the k-th smallest position (0-based)
        low, high = 0, int(max(runs.stops[-1], sticks.max() + 1 if sticks.size else 0))
        while low < high:
            mid = (low + high) // 2
            if at_most(mid) > k:
                high = mid
            else:
                low = mid + 1
        return low

    if n_rows % 2:
        median = float(kth(n_rows // 2))
    else:
        median = (kth(n_rows // 2 - 1) + kth(n_rows // 2)) / 2.0
    return at_most(int(np.floor(median)))
