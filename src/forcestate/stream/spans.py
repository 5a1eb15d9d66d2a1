"""In-memory records on several cores: the streaming identification in a few spans.

When the record is held in memory as numpy arrays and its estimated states fit in the
cache (``cache_bytes``, 32 bytes a sample), :func:`forcestate.stream.run_plan` hands it
here instead of walking the chunks: the record is cut into one span per worker thread
(or into the plan's chunks, when the chunk size cuts it finer) and every pass runs on
the spans in parallel (the compiled kernels release the GIL).

The observer filter carries state across span boundaries exactly by the scheme of
:mod:`forcestate.stream.distributed`: the first span runs from the true initial
state, the others from the zero state, all at once; a serial scan of the small
boundary states gives each span's true start delays, and the difference, a
zero-input response of the common denominator, is added to the span's outputs until
it decays below 1e-17 of its start (:func:`observer_kernels._delay_correction`).  The states are
then kept, so passes 2 (normal equations) and 3 (map and residual sums) read them
from memory without filtering again.  The results equal the chunked path up to
rounding (``tests/test_stream.py``).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from itertools import pairwise

import numpy as np

from forcestate.identification import Identification
from forcestate.stream.kernels import _transmitted_extent
from forcestate.stream.layout import refuse_non_finite
from forcestate.stream.observer_kernels import (
    _delay_correction,
    _filter_233,
    _free_response,
    carried_starts,
)
from forcestate.stream.passes import chunk_map, chunk_sums, run_passes
from forcestate.stream.source import (
    ArraySource,
    chunk_inputs,
    filter_chunk,
    initial_state,
)

MIN_SPAN = 1 << 12  # samples per span at least (shorter records use fewer threads)


def in_memory(source: ArraySource, plan, cache_bytes: int) -> bool:
    """Whether :func:`run_spans` applies: observer states of an in-memory record that fit."""
    return (
        plan.estimator == "observer"
        and plan.n_samples * 32 <= cache_bytes
        and type(source) is ArraySource
        and all(isinstance(values, np.ndarray) for values in source.arrays.values())
    )


def span_bounds(n_samples: int, workers: int, chunks=()) -> tuple:
    """(start, stop) of the spans: the plan's ``chunks`` when they cut the record finer
    than one span per worker (the chunk size is honoured: no span is longer than a
    chunk), else one span per worker, at least ``MIN_SPAN`` samples each."""
    count = max(1, min(int(workers), n_samples // MIN_SPAN))
    if len(chunks) > count:
        return tuple((int(start), int(stop)) for start, stop in chunks)
    edges = [n_samples * i // count for i in range(count + 1)]
    return tuple(pairwise(edges))


def _filter_span(source, plan, bounds, state, out) -> np.ndarray:
    """Filter samples start:stop into ``out`` from ``state`` (advanced in place)."""
    start, stop = bounds
    form = plan.form
    inputs = [source.arrays[role] for role in plan.channels]
    if form.num.shape == (2, 3, 4) and all(_plain(values) for values in inputs):
        at_start, at_end = start == 0, stop == plan.n_samples
        length = stop - start
        _filter_233(*inputs, start, length, at_start, at_end, form.num, form.den, state, out)
        _free_response(form.ad, form.cd, state, form.n_delays, out)
        if not (np.isfinite(out[-1]).all() and np.isfinite(state).all()):
            refuse_non_finite(source, start, stop)
        return state
    u_ext, at_start, at_end = chunk_inputs(source, start, stop, plan.channels)
    filter_chunk(form, u_ext, at_start, at_end, state, out, where=(source, start, stop))
    return state


def _plain(values) -> bool:
    """A contiguous 1-D float64 array the compiled filter can read in place."""
    return values.dtype == np.float64 and values.ndim == 1 and values.flags.c_contiguous


def _start_states(plan, spans, first_state, ends) -> list:
    """True start state of every span from span 0's start and the spans' end states.

    ``ends[0]`` is span 0's true end; ``ends[s]`` for s > 0 the end of a zero-state run.
    """
    later = carried_starts(plan.form, spans[1:-1], ends[0], ends[1:-1])
    return [first_state, *later]


def _correct_span(plan, index, start_state, out) -> None:
    """Add span ``index``'s true start state's response to its zero-state outputs."""
    if index == 0:
        return
    form = plan.form
    n_in, n_out, nb = form.num.shape
    delays = start_state[: form.n_delays].reshape(n_in, n_out, nb - 1).sum(axis=0)
    _delay_correction(form.den, np.ascontiguousarray(delays), out)
    free = start_state.copy()
    if free[form.n_delays + form.ad.shape[0] + 1] > 0.0:
        _free_response(form.ad, form.cd, free, form.n_delays, out)


def _transmit_span(source, plan, bounds, states, ft) -> np.ndarray:
    """F_T of a span into ``ft`` and its velocity extent [max |x'|, sum bias, rows]."""
    start, stop = bounds
    first = min(max(plan.settle_samples - start, 0), stop - start)
    extent = np.zeros(3)
    code = _transmitted_extent(
        source.read("force", start, stop),
        source.read("acceleration", start, stop),
        states,
        float(plan.mass),
        bool(plan.gains.augmented),
        first,
        ft,
        extent,
    )
    if code in (1, 2):  # 1: force or acceleration, 2: the motion estimate
        refuse_non_finite(source, start, stop)
    return extent


def run_spans(source: ArraySource, plan, workers: int = 1) -> Identification:
    """The three passes on an in-memory record, one span per worker thread.

    Parameters
    ----------
    source : ArraySource
        The record, numpy arrays in memory.
    plan : StreamPlan
        From :func:`forcestate.stream.plan_identification` (observer).
    workers : int
        Threads; one span each (at least ``MIN_SPAN`` samples), or the plan's chunks
        when there are more of them (:func:`span_bounds`).

    Returns
    -------
    Identification
    """
    n = plan.n_samples
    spans = span_bounds(n, workers, plan.chunks)
    states = np.empty((n, plan.form.cd.shape[0]))
    # F_T overwrites the bias column once the extent has summed it: no second array to
    # allocate (fresh pages cost as much as the pass) and one cache line a row
    ft = states[:, -1] if plan.gains.augmented else np.empty(n)
    views = [(states[a:b], ft[a:b]) for a, b in spans]
    first_state = initial_state(plan.form, source, plan.sample_rate, plan.channels, plan.gains.dd)
    zero = np.zeros_like(first_state)
    zero[-2] = 1.0  # free-response size (unused: its flag is 0)
    firsts = [min(max(plan.settle_samples - a, 0), b - a) for a, b in spans]
    threads = max(1, min(int(workers), len(spans)))
    with ThreadPoolExecutor(max_workers=threads) as pool:

        def run(function):
            if threads == 1:  # no thread hand-off on one thread
                return [function(i) for i in range(len(spans))]
            return list(pool.map(function, range(len(spans))))

        ends = run(
            lambda i: _filter_span(
                source, plan, spans[i], (first_state if i == 0 else zero).copy(), views[i][0]
            )
        )
        starts = _start_states(plan, spans, first_state, ends)

        def transmit(i):
            _correct_span(plan, i, starts[i], views[i][0])
            return _transmit_span(source, plan, spans[i], *views[i])

        return run_passes(
            plan,
            run(transmit),
            lambda cut: run(
                lambda i: chunk_sums(
                    plan, *views[i], firsts[i], cut, source.read("force", *spans[i]), spans[i][0]
                )
            ),
            lambda cut, coef, mean, edges: run(
                lambda i: chunk_map(plan, *views[i], firsts[i], cut, coef, mean, edges, spans[i][0])
            ),
            n_chunks=len(spans),
            engine="threads",
            chunk_size=max(b - a for a, b in spans),
        )
