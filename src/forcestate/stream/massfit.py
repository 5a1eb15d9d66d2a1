"""Streamed identification with a fitted mass (``fit_mass=True``).

The in-memory fit of the mass (:func:`forcestate.fit.problem.fit_data`) low-passes the
force and every design column, x'' included, by one zero-phase band filter
(:func:`forcestate.fit.problem.band_filter`, applied to samples ``settle:n`` of the record,
the rows left out of the fit set to zero first: :func:`forcestate.fit.problem.masked_band`)
before the least squares: the errors-in-variables bias of white accelerometer noise goes
with the noise outside the band.  Streamed, each chunk's columns are filtered on a window
reaching ``overlap`` samples either side of it (clipped to ``settle:n`` as the in-memory
filter is, its rows outside the fit zeroed alike), and its own rows of the filtered window
are kept: ``overlap`` is the reach of the filter's impulse response down to rounding
(:func:`filter_reach`, about 16 fs / fc for the 4th-order Butterworth), so the kept rows
equal the whole-record filter's to rounding.

Passes 2 and 3 of :func:`forcestate.stream.passes.run_passes` (the one pass sequence of
every engine) run on those rows (:func:`mass_passes`): the normal equations of the
filtered design [terms | x''] against the filtered force (pass 2), then, at the first
solve, the per-batch residual and score sums with the batch Grams, the map cells of the
filtered rows and the sums that give the map of F - M x'' at the final mass (pass 3).
:func:`forcestate.stream.result.finish` refines the solve and assembles the result as for
a given mass.  The engine gives the chunks' raw rows [x, x', x'', F] in chunk order,
forward or backward (:data:`Pieces`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from types import SimpleNamespace
from typing import TYPE_CHECKING

import numpy as np

from forcestate.estimation.observer_noise import StateMoments
from forcestate.forcemap import cell_index
from forcestate.stream.signs import sign_run
from forcestate.stream.source import FitSums
from forcestate.terms import StateData, design_matrix

if TYPE_CHECKING:
    from forcestate.stream.chunked import StreamPlan

__all__ = [
    "BandFilter",
    "band_of",
    "chunk_cells",
    "chunk_pass",
    "chunk_sums",
    "filter_reach",
    "filtered_chunks",
    "mass_passes",
    "window_span",
]

# (chunk index, raw rows (n, 4) of x [m], x' [m/s], x'' [m/s^2], F [N]) of every chunk
Pieces = Callable[[], Iterable[tuple[int, np.ndarray]]]
# rows lo:hi of chunk ``index`` past the start-up (and before a two-sided estimator's end)
RowsRange = Callable[[int], tuple[int, int]]
# the used rows (bool, (n,)) of chunk ``index`` from its raw rows
UsedRows = Callable[[int, np.ndarray], np.ndarray]

REACH_MARGIN = 32  # samples beyond the impulse response's reach (sosfiltfilt's edge padding)


@dataclass(frozen=True)
class BandFilter:
    """The band filter of a fitted mass and the overlap its windows need.

    Attributes
    ----------
    apply : callable or None
        ``apply(rows, used)``: rows (n, k) filtered along axis 0 by
        :func:`forcestate.fit.problem.band_filter`'s zero-phase low-pass, the rows outside
        ``used`` (bool, (n,)) set to zero first (:func:`forcestate.fit.problem.masked_band`);
        None when the in-memory fit has no filter (cut-off above 0.4 fs).
    overlap : int
        Samples either side of a chunk its filtered window reaches [samples].
    """

    apply: Callable[[np.ndarray], np.ndarray] | None
    overlap: int


def filter_reach(apply: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> int:
    """Samples either side of an impulse over which ``apply``'s response exceeds rounding
    (1e-16 of its peak), plus ``REACH_MARGIN`` [samples]."""
    half = 1 << 12
    while True:
        probe = np.zeros(2 * half + 1)
        probe[half] = 1.0
        response = np.abs(apply(probe, np.ones(probe.size, dtype=bool)))
        above = np.flatnonzero(response > np.finfo(float).eps * response.max())
        reach = int(max(half - above[0], above[-1] - half))
        if reach < half // 2 or half >= 1 << 24:
            return reach + REACH_MARGIN
        half *= 2


def band_of(source, plan: StreamPlan) -> BandFilter:
    """The in-memory band filter of a fitted mass (designed from the record's force by
    :func:`forcestate.fit.problem.band_filter`), applied to whole windows."""
    from forcestate.fit.problem import band_sos, masked_band

    record = SimpleNamespace(
        force=source.read("force", 0, plan.n_samples), sample_rate=plan.sample_rate
    )
    sos = band_sos(record)
    if sos is None:
        return BandFilter(None, 0)

    def apply(rows, used):
        return masked_band(sos, rows, used)

    return BandFilter(apply, filter_reach(apply))


def _columns(plan: StreamPlan, raw: np.ndarray) -> np.ndarray:
    """[terms | x'' | F] of raw rows [x, x', x'', F], shape (n, n_terms + 2)."""
    state = StateData(raw[:, 0], raw[:, 1], plan.sample_rate)
    return np.column_stack([design_matrix(plan.names, state, plan.shape), raw[:, 2:4]])


def window_span(plan: StreamPlan, band: BandFilter, index: int) -> tuple[int, int]:
    """(first, last) chunk whose rows the filtered window of chunk ``index`` reads."""
    start, stop = plan.chunks[index]
    if band.apply is None or stop <= plan.settle_samples:
        return index, index
    lo = max(start - band.overlap, plan.settle_samples)
    hi = min(stop + band.overlap, plan.n_samples)
    size = plan.chunks[0][1] - plan.chunks[0][0]  # every chunk but the last is this long
    last = len(plan.chunks) - 1
    return min(lo // size, last), min((hi - 1) // size, last)


def chunk_pass(
    plan: StreamPlan, band: BandFilter, index: int, raws: dict, rows_range: RowsRange, cut: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(raw rows, filtered rows, used rows) of chunk ``index`` from the raw rows of the
    chunks of its window (``raws``, by chunk index, :func:`window_span`; ``rows_range(j)``
    the rows of chunk j that may be used): what a task of the Dask engine computes for one
    chunk."""
    held = {
        j: (raw, _columns(plan, raw), _used(plan, raw, rows_range(j), cut))
        for j, raw in raws.items()
    }
    filtered = _window(plan, band, held, index, window_span(plan, band, index))
    raw, _, used = held[index]
    return raw, filtered, used


def filtered_chunks(
    plan: StreamPlan,
    pieces: Iterable[tuple[int, np.ndarray]],
    band: BandFilter,
    used_rows: UsedRows,
) -> Iterator[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
    """(index, raw rows, filtered [terms | x'' | F], used rows) of every chunk, in the order
    given (``used_rows(index, raw)``: the chunk's used rows, bool (n,)).

    Rows from the start-up ``plan.settle_samples`` on are the chunk's rows of its window
    ``max(start - overlap, settle):min(stop + overlap, n)`` filtered by ``band`` (the
    window's unused rows zeroed first); earlier rows are left as they are (as in memory).
    ``pieces`` comes forward or backward in chunk order; a chunk is filtered once its
    window's chunks have arrived and dropped once no window needs it, so at most about
    2 overlap / chunk + 3 chunks are held.
    """
    chunks = plan.chunks

    def span(index):
        return window_span(plan, band, index)

    def ready(index):  # every chunk of the window has arrived
        first, last = span(index)
        return all(j in held for j in range(first, last + 1))

    held, waiting, done = {}, [], set()
    for index, raw in pieces:
        held[index] = (raw, _columns(plan, raw), used_rows(index, raw))
        waiting.append(index)
        while waiting and ready(waiting[0]):
            current = waiting.pop(0)
            raw_rows, _, used = held[current]
            yield current, raw_rows, _window(plan, band, held, current, span(current)), used
            done.add(current)
            for j in [j for j in held if all(k in done for k in _readers(j, span, len(chunks)))]:
                del held[j]


def _readers(index: int, span, n_chunks: int) -> range:
    """The chunks whose windows may read chunk ``index`` (its neighbours within reach)."""
    lo = hi = index
    while lo > 0 and span(lo - 1)[1] >= index:
        lo -= 1
    while hi < n_chunks - 1 and span(hi + 1)[0] <= index:
        hi += 1
    return range(lo, hi + 1)


def _window(plan: StreamPlan, band: BandFilter, held: dict, index: int, chunks_read) -> np.ndarray:
    """Chunk ``index``'s filtered columns from its window over the held chunks."""
    start, stop = plan.chunks[index]
    columns = held[index][1]
    if band.apply is None or stop <= plan.settle_samples:
        return columns
    first_chunk, last_chunk = chunks_read
    lo = max(start - band.overlap, plan.settle_samples)
    hi = min(stop + band.overlap, plan.n_samples)
    base = plan.chunks[first_chunk][0]
    joined = np.concatenate([held[j][1] for j in range(first_chunk, last_chunk + 1)])
    used = np.concatenate([held[j][2] for j in range(first_chunk, last_chunk + 1)])
    filtered = band.apply(joined[lo - base : hi - base], used[lo - base : hi - base])
    out = columns.copy()
    keep = max(start, plan.settle_samples)
    out[keep - start :] = filtered[keep - lo : stop - lo]
    return out


def _used(plan: StreamPlan, raw: np.ndarray, rows: tuple[int, int], cut: float) -> np.ndarray:
    """The chunk's used rows: within ``rows`` and |x'| >= cut [m/s], bool (n,)."""
    used = np.zeros(raw.shape[0], dtype=bool)
    used[rows[0] : rows[1]] = np.abs(raw[rows[0] : rows[1], 1]) >= cut
    return used


def chunk_sums(plan: StreamPlan, raw, filtered, used, offset: int = 0) -> FitSums:
    """Pass 2 of one chunk: normal equations of the filtered [terms | x''] against the
    filtered F, the used rows' range of x and x', and [sum x''^2, sum F^2, sum x^2,
    sum x'^2] of the raw used rows (the error analysis) after n_labels zeros, and their
    velocity reversals (``offset``: the record index [samples] of the chunk's first row);
    for the observer, the StateMoments of the raw x, x', F past the start-up transient."""
    labels = plan.labels
    design, target = filtered[used, : len(labels)], filtered[used, len(labels)]
    x, v, a, f = (raw[used, k] for k in range(4))
    if not used.any():
        extremes = np.array([np.inf, -np.inf, np.inf, -np.inf])
    else:
        extremes = np.array([x.min(), x.max(), v.min(), v.max()])
    inertia = np.concatenate([np.zeros(len(labels)), [a @ a, f @ f, x @ x, v @ v]])
    first = min(max(plan.settle_samples - offset, 0), raw.shape[0])
    settled = raw[first:] if plan.estimator == "observer" else raw[:0]
    return FitSums(
        labels,
        design.T @ design,
        design.T @ target,
        int(used.sum()),
        float(target.sum()),
        extremes,
        inertia,
        sign_run(raw[:, 1], used, offset),
        StateMoments.of(settled[:, 0], settled[:, 1], settled[:, 3]),
    )


def chunk_cells(plan: StreamPlan, raw, filtered, used, coef, mean, edges, offset) -> tuple:
    """Pass 3 of one chunk: (cells, batch sums, mass cells).

    cells (n_cells, 3 + n_labels): count, sum and sum of squares of the filtered F, sums of
    the filtered [terms | x''] (the rows of a fit on the map); batch sums (n_batches,
    3 + n_labels + n_labels^2) as :func:`forcestate.stream.source.map_of_chunk`'s; mass cells
    (n_cells, 5): sum F, sum F^2, sum x'', sum x'' F, sum x''^2 of the raw rows (the map of
    F - M x'' at the final M).
    """
    p = len(plan.labels)
    design, target = filtered[used, :p], filtered[used, p]
    x, v, a, f = (raw[used, k] for k in range(4))
    n_cells = (edges[0].size - 1) * (edges[1].size - 1)
    cell = cell_index(x, v, edges[0], edges[1])
    inside = cell >= 0
    cell = cell[inside]

    def per_cell(*columns):
        return np.column_stack([np.bincount(cell, c[inside], n_cells) for c in columns])

    cells = per_cell(np.ones(target.size), target, target**2, *design.T)
    mass_cells = per_cell(f, f * f, a, a * f, a * a)
    residual = target - design @ coef
    bounds = edges[2] if len(edges) > 2 else np.array([0, plan.n_samples])
    batch = np.searchsorted(bounds, offset + np.flatnonzero(used), "right") - 1
    resid = np.zeros((bounds.size - 1, 3 + p + p * p))
    for b in np.unique(batch):
        rows = batch == b
        d, r, y = design[rows], residual[rows], target[rows]
        resid[b, :3] = [r @ r, (y - mean) @ (y - mean), y @ y]
        resid[b, 3 : 3 + p] = d.T @ r
        resid[b, 3 + p :] = (d.T @ d).ravel()
    return cells, resid, mass_cells


def mass_passes(
    plan: StreamPlan, pieces: Pieces, rows_range: RowsRange, band: BandFilter
) -> tuple[Callable, Callable]:
    """(sums_pass, map_pass) of a fitted mass for :func:`forcestate.stream.passes.run_passes`.

    Parameters
    ----------
    plan : StreamPlan
        The plan (``fit_mass``; its mass 0, so pass 1's F_T is F).
    pieces : callable
        ``pieces()``: (index, raw rows [x, x', x'', F]) of every chunk, forward or backward.
    rows_range : callable
        ``rows_range(index)``: rows lo:hi of the chunk that may be used.
    band : BandFilter
        From :func:`band_of`.

    Returns
    -------
    sums_pass : callable
        ``sums_pass(cut)``: each chunk's :class:`FitSums` of the filtered rows (pass 2).
    map_pass : callable
        ``map_pass(cut, coef, mean, edges)``: each chunk's (cells, batch sums, mass cells)
        (pass 3, :func:`chunk_cells`).
    """

    def each(cut, function):
        def used_rows(index, raw):
            return _used(plan, raw, rows_range(index), cut)

        for index, raw, filtered, used in filtered_chunks(plan, pieces(), band, used_rows):
            yield function(index, raw, filtered, used)

    def sums_pass(cut):
        def sums(index, raw, filtered, used):
            return chunk_sums(plan, raw, filtered, used, plan.chunks[index][0])

        return each(cut, sums)

    def map_pass(cut, coef, mean, edges):
        def cells(index, raw, filtered, used):
            offset = plan.chunks[index][0]
            return chunk_cells(plan, raw, filtered, used, coef, mean, edges, offset)

        return each(cut, cells)

    return sums_pass, map_pass
