"""Streamed term selection (``terms="auto"``): the candidates judged chunk by chunk, then
the chosen terms fitted by the streamed fixed-term passes.

The selection reads, per chunk and in record order, what the in-memory selection
(:func:`forcestate.fit.auto_terms.select_on_rows`, equation objective) reads on the whole
record: x, x', the target (F_T with a given mass, F with the mass fitted), the used
samples of the selection's mask (:func:`forcestate.fit.problem.used_samples` with
``auto``: the start-up and, for the smoother, the end transient dropped; the friction
floor max(fraction x max |x'|, 3 sigma_v) with the guard of one sample either side, read
across chunk bounds from the neighbouring chunks' first and last sample), x'' (the
extra column of a fitted mass) or dM x'' (the stated mass uncertainty's force), and the
stick velocity scale (:func:`forcestate.fit.sticks.stick_velocity_scale`).  These go to
:func:`forcestate.fit.selection_stats.select_from_chunks`, whose result equals the
in-memory selection to the order of the sums.  The chosen terms are then fitted by
:func:`forcestate.stream.chunked.run_plan` on the plan with those terms, which is the
in-memory fit of the chosen terms (the in-memory identify refits them as if given).

Every shape parameter of the candidates must be given: a shape value searched on a grid
agrees with the in-memory search only to ~1e-7 (:mod:`forcestate.fit.selection_stats`).
The observer's chunks are filtered again for each pass from the states recorded at the
chunk starts (memory bounded by the chunk size).  The smoother yields its chunks
last-to-first, so its selection rows (x, x', x'', F_T: 32 bytes a sample) are spilled to
one temporary file at their record offsets and read back one chunk at a time in record
order for the passes of the selection (memory bounded by the chunk size, disk 32 bytes a
sample; the file is unlinked from the start, so it goes with its handle, also on an
error or a kill).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import contextmanager
from dataclasses import replace
from itertools import chain

import numpy as np

from forcestate.errors import InputError
from forcestate.fit.linear import NOISE_MULTIPLE
from forcestate.model import passivity_warnings
from forcestate.terms import get_term, parse_terms, shape_names

__all__ = ["identify_auto", "library_of"]


def library_of(library=None) -> tuple[str, ...]:
    """The candidate terms: ``library`` or the in-memory default
    (:data:`forcestate.fit.selection.DEFAULT_LIBRARY`)."""
    from forcestate.fit.selection import DEFAULT_LIBRARY

    return parse_terms(DEFAULT_LIBRARY if library is None else library)


def free_shape_names(library, shape) -> list[str]:
    """Shape parameters the candidates need that ``shape`` does not give."""
    return [name for name in shape_names(library) if name not in (shape or {})]


SPILL_COLUMNS = 4  # x [m], x' [m/s], x'' [m/s^2], F_T [N] of a sample, float64 each
SPILL_SAMPLE_BYTES = 8 * SPILL_COLUMNS


def _no_room(directory: str, needed: int, reason: str) -> InputError:
    return InputError(
        f"the smoother's term selection spills {needed} bytes ({SPILL_SAMPLE_BYTES} a sample) "
        f"to the temporary directory {directory}, which failed ({reason}); free space "
        "there or point TMPDIR at a larger disk"
    )


def _write_at(spill, values: np.ndarray, offset: int) -> None:
    """Write the bytes of contiguous ``values`` at byte ``offset`` of the raw file ``spill``."""
    view = memoryview(values).cast("B")
    spill.seek(offset)
    while view.nbytes:
        view = view[spill.write(view) :]


def _read_at(spill, out: np.ndarray, offset: int) -> None:
    """Fill contiguous ``out`` from byte ``offset`` of the raw file ``spill``."""
    view = memoryview(out).cast("B")
    spill.seek(offset)
    while view.nbytes:
        count = spill.readinto(view)
        if not count:
            raise InputError("the term selection's spill file ended early")
        view = view[count:]


@contextmanager
def _smoother_pieces(source, plan, directory=None):
    """``pieces()`` -> (first sample, x [m], x' [m/s], x'' [m/s^2], F_T [N]) of every
    chunk in record order, the smoother's last-to-first chunks spilled to a file.

    Each chunk's rows go to one temporary file (:func:`tempfile.TemporaryFile`, unlinked
    from the start: removed when the context exits, on an error too) as four contiguous
    float64 columns at byte ``SPILL_SAMPLE_BYTES * start``; ``pieces()`` reads them back
    one chunk at a time into fresh arrays (the values bit for bit), so memory stays a few
    chunks whatever the record length.

    Parameters
    ----------
    source : ArraySource
        The record.
    plan : StreamPlan
        The smoother's plan of the candidate terms.
    directory : str or Path, optional
        Where the file goes (default :func:`tempfile.gettempdir`, i.e. TMPDIR).

    Raises
    ------
    InputError
        The directory lacks room for ``SPILL_SAMPLE_BYTES * n_samples`` bytes (checked
        first, and a failed write: a full disk).
    """
    from forcestate.stream.smoother import smoothed_chunks

    directory = tempfile.gettempdir() if directory is None else os.fspath(directory)
    needed = SPILL_SAMPLE_BYTES * plan.n_samples
    try:
        free = shutil.disk_usage(directory).free
        spill = tempfile.TemporaryFile(dir=directory, buffering=0)
    except OSError as exc:
        raise _no_room(directory, needed, exc.strerror or str(exc)) from None
    with spill:
        if free < needed:
            raise _no_room(directory, needed, f"{free} bytes free")
        for index, states, ft, _, _, acceleration in smoothed_chunks(source, plan):
            start, stop = plan.chunks[index]
            columns = (states[:, 0], states[:, 1], acceleration, ft)
            for j, column in enumerate(columns):
                offset = SPILL_SAMPLE_BYTES * start + 8 * (stop - start) * j
                try:
                    _write_at(spill, np.ascontiguousarray(column, dtype=np.float64), offset)
                except OSError as exc:
                    raise _no_room(directory, needed, exc.strerror or str(exc)) from None

        def pieces():
            for start, stop in plan.chunks:
                rows = np.empty((SPILL_COLUMNS, stop - start))
                _read_at(spill, rows, SPILL_SAMPLE_BYTES * start)
                yield start, rows[0], rows[1], rows[2], rows[3]

        yield pieces


def _selection_chunks(pieces, plan, threshold: float, fit_mass: bool, mass_force_scale: float):
    """``chunks()`` of :func:`select_from_chunks`: the selection's mask per chunk, its
    one-sample guard read across the chunk bounds."""
    from forcestate.fit.selection_stats import SelectionChunk

    n, settle = plan.n_samples, plan.settle_samples
    tail = settle if plan.estimator == "smoother" else 0

    def low_of(v):
        return (v < threshold) & (v > -threshold)

    def chunks():
        held, before = None, False  # the previous piece; its last sample was low
        for piece in chain(pieces(), [None]):  # one piece ahead, not the record
            if held is not None:
                first, x, v, acceleration, target = held
                low = low_of(v)
                after = bool(low_of(piece[2][:1]).any()) if piece is not None else False
                padded = np.concatenate([[before], low, [after]])
                guarded = padded[:-2] | padded[1:-1] | padded[2:]
                position = first + np.arange(v.size)
                used = ~guarded & (position >= settle) & (position < n - tail)
                yield SelectionChunk(
                    first,
                    x,
                    v,
                    target,
                    used,
                    extra=acceleration if fit_mass else None,
                    mass_force=None if fit_mass else mass_force_scale * acceleration,
                )
                before = bool(low[-1])
            held = piece

    return chunks


def identify_auto(source, plan, *, library, observer_pieces, fit):
    """The streamed ``terms="auto"``: the selection on the candidates' plan ``plan``, then
    the chosen terms fitted by ``fit`` (the engine's passes).

    Parameters
    ----------
    source : ArraySource
        The record.
    plan : StreamPlan
        The plan of the candidate terms ``library`` (every shape parameter given).
    library : tuple of str
        The candidate terms.
    observer_pieces : callable
        ``observer_pieces(source, plan)() -> iterable of (first sample, x [m], x' [m/s],
        x'' [m/s^2], F_T [N])``, the observer's chunks in record order
        (:func:`forcestate.stream.chunked.observer_pieces`; given by the engine, which
        imports this module).
    fit : callable
        ``fit(plan) -> Identification``: the streamed fit of a plan's terms
        (:func:`forcestate.stream.chunked.run_plan`).

    Returns
    -------
    Identification
        With the selection attached, ``options.terms`` "auto" and the selection's warnings
        in the in-memory order (before the error analysis's).
    """
    from forcestate.fit.diagnostics import selection_warnings

    if plan.fit_on != "samples":
        raise InputError("terms='auto' fits on samples; use fit_on='samples'")
    free = free_shape_names(library, plan.shape)
    if free:
        raise InputError(
            f"streamed term selection needs every shape parameter given ({', '.join(free)}; "
            "give them with --shape NAME=VALUE)"
        )
    if plan.estimator == "smoother":
        with _smoother_pieces(source, plan) as pieces:
            selection = _select(pieces, plan, library)
    else:
        selection = _select(observer_pieces(source, plan), plan, library)
    names = tuple(selection.terms)
    if not names:
        raise InputError("term selection found no term that explains the force")
    sign = any(get_term(name).uses_sign for name in names)
    used_shape = {k: v for k, v in plan.shape.items() if k in shape_names(names)}  # as memory
    chosen = replace(
        plan,
        names=names,
        shape=used_shape,
        sign_fraction=plan.sign_velocity_fraction if sign else None,
    )
    result = fit(chosen)
    # the result's warnings end with the error analysis's and the negative coefficients'
    # (stream.result.finish); the selection's go before them, as in memory
    analysis = () if result.analysis is None else tuple(result.analysis.warnings())
    tail = (*analysis, *passivity_warnings(result.model))
    fitted = result.warnings[: len(result.warnings) - len(tail)]
    noted = selection_warnings(selection, names, result.uncertainty)
    return replace(
        result,
        selection=selection,
        options={**result.options, "terms": "auto", "shape": dict(plan.shape)},
        warnings=(*fitted, *noted, *tail),
    )


def _select(pieces, plan, library):
    """The selection of :func:`select_from_chunks` on the chunks ``pieces()`` (record
    order) of the candidates' plan."""
    from forcestate.fit.selection_stats import select_from_chunks
    from forcestate.fit.sticks import STICK_RESOLUTION

    smoother = plan.estimator == "smoother"
    settle = plan.settle_samples
    tail = settle if smoother else 0
    vmax = 0.0
    for first, _, v, _, _ in pieces():  # the in-memory peak: past the transients
        lo, hi = max(settle - first, 0), min(plan.n_samples - tail - first, v.size)
        if hi > lo:
            vmax = max(vmax, float(np.max(np.abs(v[lo:hi]))))
    velocity_std = float(plan.gains.std["velocity"]) if smoother else None
    threshold = plan.sign_velocity_fraction * vmax
    if velocity_std is not None:
        threshold = max(threshold, NOISE_MULTIPLE * velocity_std)
    scale_force = 0.0 if plan.fit_mass else plan.mass_uncertainty * plan.mass
    chunks = _selection_chunks(pieces, plan, threshold, plan.fit_mass, scale_force)
    velocity_scale = None
    if velocity_std is not None:  # stick_velocity_scale: the peak |x'| of the used samples
        peak = 0.0
        for chunk in chunks():
            if chunk.used.any():
                peak = max(peak, float(np.max(np.abs(chunk.velocity[chunk.used]))))
        velocity_scale = max(velocity_std, STICK_RESOLUTION * peak)
    return select_from_chunks(
        chunks,
        sample_rate=plan.sample_rate,
        library=library,
        velocity_scale=velocity_scale,
        shape=plan.shape,
    )
