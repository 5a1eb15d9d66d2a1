"""The pass sequence of the streamed identification, one definition for every engine.

After its estimator pass (pass 1: the states chunk by chunk and each chunk's velocity
extent), every engine (chunks in turn, :mod:`forcestate.stream.chunked`; spans on threads,
:mod:`forcestate.stream.spans`; the streamed smoother, :mod:`forcestate.stream.smoother`;
Dask tasks, :mod:`forcestate.stream.distributed`) runs the same reductions: the friction
threshold from max |x'|, pass 2 (normal equations, data range, inertia sums) merged over the
chunks, the first solve and the map grid, pass 3 (map cells, residual and batch sums) added
over the chunks, and :func:`forcestate.stream.result.finish`.  An engine gives only how it
runs a pass over its chunks.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from forcestate.estimation.observer_noise import StateMoments
from forcestate.identification import Identification
from forcestate.stream.result import PassOutputs, edges_of, finish
from forcestate.stream.source import (
    FitSums,
    combine_extents,
    empty_sums,
    initial_fit,
    map_of_chunk,
    sums_of_chunk,
    threshold_of,
)

if TYPE_CHECKING:  # the plan is made in stream.chunked, which imports this module
    from forcestate.stream.chunked import StreamPlan

__all__ = ["chunk_map", "chunk_sums", "run_passes"]

SumsPass = Callable[[float], Iterable[FitSums]]
MapPass = Callable[[float, np.ndarray, float, tuple], Iterable[tuple[np.ndarray, ...]]]


def run_passes(
    plan: StreamPlan,
    extents: Iterable[np.ndarray],
    sums_pass: SumsPass,
    map_pass: MapPass,
    *,
    n_chunks: int,
    engine: str,
    threshold: Callable[[StreamPlan, float], float] = threshold_of,
    chunk_size: int | None = None,
) -> Identification:
    """Passes 2 and 3 and the result, from the per-chunk extents of pass 1.

    Parameters
    ----------
    plan : StreamPlan
        The identification plan.
    extents : iterable of ndarray, shape (3,)
        Per chunk [max |x'| [m/s], sum of the estimated bias [m/s^2], rows summed] of the
        used rows (:func:`forcestate.stream.source.combine_extents`).
    sums_pass : callable
        ``sums_pass(threshold)``: each chunk's :class:`FitSums` (pass 2), in chunk order.
    map_pass : callable
        ``map_pass(threshold, coef, mean, edges)``: each chunk's (cells, resid) sums (pass 3),
        with a fitted mass (cells, resid, mass cells) (:mod:`forcestate.stream.massfit`).
    n_chunks : int
        Chunks (or spans) the record was read in.
    engine : str
        ``"chunked"``, ``"threads"`` or ``"dask"`` (reported in the options).
    threshold : callable
        ``threshold(plan, vmax)``: |x'| [m/s] below which used rows are dropped.
    chunk_size : int, optional
        Samples of the longest piece when the pieces are not the plan's chunks (spans).
    """
    vmax, mean_bias = combine_extents(extents)
    cut = threshold(plan, vmax)
    sums = empty_sums(plan.labels)
    for part in sums_pass(cut):
        sums = sums.merged(part)
    coef, mean = initial_fit(sums)
    edges = edges_of(plan, sums)
    maps = list(map_pass(cut, coef, mean, edges))
    passes = PassOutputs(
        vmax=vmax,
        mean_bias=mean_bias,
        sums=sums,
        coef=coef,
        cells=sum(m[0] for m in maps),
        resid=sum(m[1] for m in maps),
        mass_cells=sum(m[2] for m in maps) if plan.fit_mass else None,
    )
    return finish(plan, passes, n_chunks=n_chunks, engine=engine, chunk_size=chunk_size)


def chunk_sums(
    plan: StreamPlan,
    states: np.ndarray,
    ft: np.ndarray,
    first: int,
    cut: float,
    force: np.ndarray,
    offset: int = 0,
) -> FitSums:
    """Pass 2 on one chunk: the plan's terms on its states [m, m/s] and F_T [N], rows from
    ``first`` with |x'| >= ``cut`` [m/s] (:func:`forcestate.stream.source.sums_of_chunk`),
    the chunk's first row being sample ``offset`` of the record; for the observer with the
    :class:`StateMoments` of its rows from ``first`` (the damping-bias warning)."""
    sums = sums_of_chunk(states, ft, first, cut, plan.names, plan.shape, force, offset)
    if plan.estimator != "observer":
        return sums
    moments = StateMoments.of(states[first:, 0], states[first:, 1], np.asarray(force)[first:])
    return replace(sums, moments=moments)


def chunk_map(
    plan: StreamPlan,
    states: np.ndarray,
    ft: np.ndarray,
    first: int,
    cut: float,
    coef: np.ndarray,
    mean: float,
    edges: tuple,
    offset: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Pass 3 on one chunk: (cells, resid) at the first solve ``coef`` on the map grid
    ``edges``, the chunk starting at sample ``offset`` of the record
    (:func:`forcestate.stream.source.map_of_chunk`)."""
    column_sums = plan.fit_on == "map"
    names, shape = plan.names, plan.shape
    return map_of_chunk(
        states, ft, first, cut, names, shape, coef, mean, edges, column_sums, offset=offset
    )
