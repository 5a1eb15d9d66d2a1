"""Chunked, streaming identification in memory bounded by the chunk size.

Every heavy step of the pipeline is a reduction over samples with a small carried
state, so a record is processed chunk by chunk and never held whole:

* the estimation filter (:mod:`forcestate.estimation.observer`) is the discrete
  state-space recursion s_{k+1} = Ad s_k + Bd u_k, y_k = Cd s_k + Dd u_k on the
  pre-corrected inputs; its state (3 numbers) is carried from chunk to chunk, and
  the pre-correction reads one sample on either side of a chunk;
* the force-state map is per-cell count, sum and sum of squares;
* the linear fit accumulates the normal equations G = A^T A, A^T y of the raw
  columns, scales them by the column RMS afterwards (``fit.linear``'s scaling) and
  refines the solution once with A^T r from an exact residual pass, so its error is
  of order eps * cond (not cond^2).

Three passes read the record: (1) run the filter, record the state at each chunk
start and find max |x'| (the friction threshold of :func:`fit.linear.sample_mask`);
(2) the mask, the data range of the map grid, the normal equations and the inertia
sums of the error analysis; (3) the map, the residual sums and the refinement, cut at
the batch bounds of the batch-means uncertainty (per batch A^T r and A^T A).  Passes 2
and 3 restart the filter at each chunk from its recorded state, which is also what
:mod:`forcestate.stream.distributed` does in parallel.  A record held in memory whose
states fit ``cache_bytes`` is not walked chunk by chunk: :mod:`forcestate.stream.spans`
filters it once, on one span per worker thread (state carried across spans exactly),
and runs passes 2 and 3 on the kept states.  The results equal
:func:`forcestate.pipeline.identify` with the observer to a relative 1e-9
(``tests/test_stream.py``), standard errors and error analysis included.  With
``estimator="smoother"`` the Kalman/RTS smoother streams the record forward and back
(:mod:`forcestate.stream.smoother`), with the same three reductions and the same
equality to the in-memory path.  With ``fit_mass=True`` passes 2 and 3 run on the
band-filtered rows of :mod:`forcestate.stream.massfit` (the in-memory filter of a fitted
mass on overlapping windows of the chunks), with the same equality.

The implementation is split into :mod:`forcestate.stream.kernels` (numba kernels),
:mod:`forcestate.stream.source` (sources, filter form, :class:`FitSums`),
:mod:`forcestate.stream.result` (:func:`finish`, into the one result class
:class:`forcestate.identification.Identification`), :mod:`forcestate.stream.smoother` and
:mod:`forcestate.stream.plan_steps` (the option checks of :func:`plan_identification`);
the public names are importable from here.

Term bases are evaluated by a compiled kernel keyed by term name; every registered
term except the memory term ``kappa`` is supported and is cross-checked against
:func:`forcestate.terms.design_matrix` in the tests.  With ``test_frequency`` not
given, the observer is designed for the in-memory rule read from the source
(:func:`estimation.states.segment_power_frequency`: the force read whole up to
``EXACT_SPECTRUM_LIMIT`` samples and its spectrum taken as in memory, a
segment-averaged one past that).  With the smoother
(``restore_gain``, the default) its in-band gain is divided out of the smoothed chunks as
in memory (:func:`forcestate.stream.smoother.restored_chunks`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forcestate.errors import InputError
from forcestate.estimation.observer import ObserverGains, observer_gains
from forcestate.estimation.smoother import smoother_warnings
from forcestate.estimation.states import observer_noise_levels
from forcestate.fit.consistency import BandGain
from forcestate.fit.linear import DEFAULT_SIGN_VELOCITY_FRACTION
from forcestate.identification import Identification, RecordSummary
from forcestate.stream.kernels import TERM_CODES  # noqa: F401
from forcestate.stream.mapped import open_source
from forcestate.stream.passes import chunk_map, chunk_sums, run_passes
from forcestate.stream.plan_steps import checked_chunks, checked_model_options, map_and_sign_fields
from forcestate.stream.result import StreamStatistics, edges_of, finish  # noqa: F401
from forcestate.stream.smoother import design_stream_smoother, run_smoother_plan
from forcestate.stream.source import (  # noqa: F401  (the public names of forcestate.stream)
    EXACT_SPECTRUM_LIMIT,
    SPECTRUM_SEGMENT,
    ArraySource,
    FilterForm,
    FitSums,
    _codes,
    chunk_inputs,
    combine_extents,
    empty_sums,
    filter_chunk,
    filter_form,
    initial_fit,
    initial_state,
    map_of_chunk,
    stream_frequency,
    sums_of_chunk,
    threshold_of,
    transmitted_chunk,
)
from forcestate.stream.spans import in_memory, run_spans
from forcestate.threads import single_threaded_blas

DEFAULT_CHUNK_SIZE = 1 << 18
DEFAULT_CACHE_BYTES = 64 << 20  # estimated states kept between passes (32 bytes a sample)


# ----------------------------------------------------------------------------- plan
@dataclass(frozen=True)
class StreamPlan:
    """Everything the per-chunk passes need; small and picklable.

    Attributes
    ----------
    names : tuple of str
        Term names.
    shape : dict
        Fixed shape parameters.
    mass : float
        M [kg] (0 when fitted).
    gains : ObserverGains or SmootherGains
        The designed estimation filter.
    form : FilterForm or None
        The observer's transfer-function form (None for the smoother).
    channels : tuple of str
        Filter inputs in order (acceleration, displacement[, velocity]).
    chunks : tuple of (int, int)
        Sample ranges start:stop of the chunks.
    settle_samples : int
        Leading samples left out of the fit and the map.
    sign_fraction : float or None
        Friction threshold fraction of max |x'|, None without sign terms.
    map_bins : tuple of int
        Cells per axis.
    map_min_count : int
        Cells with fewer samples are holes.
    fit_on : str
        ``"samples"`` or ``"map"``.
    n_samples : int
        Length of the record.
    sample_rate : float
        fs [Hz].
    source : str
        Name of the record.
    test_frequency : float
        Highest test frequency used by the observer design [Hz]; for the smoother the
        frequency below which 1 % of the force power lies.
    estimator : str
        ``"observer"`` or ``"smoother"``.
    warnings : tuple of str
        Warnings of the estimator design.
    mass_uncertainty : float
        Relative uncertainty of the mass propagated by the error analysis (0.02).
    record : RecordSummary or None
        The record's description (channels, units, the reader's warnings) for the result.
    fit_mass : bool
        M is fitted with the coefficients (``mass`` is then 0: pass 1's F_T is F), on the
        band-filtered rows of :mod:`forcestate.stream.massfit`.
    restore_gain : bool
        The smoother's in-band gain restoration was asked (as ``forcestate.identify``).
    sign_velocity_fraction : float
        The friction threshold fraction as given (recorded in the options, as in memory,
        also without a sign term).
    band_gain : BandGain or None
        The smoother's in-band gain divided out of its chunks (None: not restored).
    noise_levels : tuple of (str, float)
        The observer's channels' noise standard deviations (SI) on the segment of
        :func:`forcestate.estimation.observer_noise.segment_noise_levels` (its damping-bias
        warning); empty for the smoother.
    """

    names: tuple[str, ...]
    shape: dict[str, float]
    mass: float
    gains: ObserverGains
    form: FilterForm
    channels: tuple[str, ...]
    chunks: tuple[tuple[int, int], ...]
    settle_samples: int
    sign_fraction: float | None
    map_bins: tuple[int, int]
    map_min_count: int
    fit_on: str
    n_samples: int
    sample_rate: float
    source: str
    test_frequency: float
    estimator: str = "observer"
    warnings: tuple[str, ...] = ()
    mass_uncertainty: float = 0.02
    record: RecordSummary | None = None
    fit_mass: bool = False
    restore_gain: bool = True
    band_gain: BandGain | None = None
    sign_velocity_fraction: float = DEFAULT_SIGN_VELOCITY_FRACTION
    noise_levels: tuple[tuple[str, float], ...] = ()

    @property
    def labels(self) -> tuple[str, ...]:
        """The fitted quantities: the terms, then ``mass`` when it is fitted."""
        return (*self.names, "mass") if self.fit_mass else self.names

    def first_row(self, index: int) -> int:
        """Rows of chunk ``index`` before this one are in the start-up transient."""
        start, stop = self.chunks[index]
        return min(max(self.settle_samples - start, 0), stop - start)


def plan_identification(
    source: ArraySource,
    *,
    mass: float | None = None,
    terms,
    shape: dict | None = None,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    test_frequency: float | None = None,
    gains=None,
    augmented: bool = True,
    fit_on: str = "samples",
    map_bins=(25, 25),
    map_min_count: int = 3,
    sign_velocity_fraction: float = DEFAULT_SIGN_VELOCITY_FRACTION,
    estimator: str = "observer",
    estimator_options: dict | None = None,
    mass_uncertainty: float = 0.02,
    fit_mass: bool = False,
    restore_gain: bool = True,
) -> StreamPlan:
    """Validate the options and design the filter (see :func:`identify_stream`)."""
    names, shape, mass, mass_uncertainty = checked_model_options(
        terms, shape, mass, fit_mass=fit_mass, fit_on=fit_on, mass_uncertainty=mass_uncertainty
    )
    chunk_size, chunks = checked_chunks(source, chunk_size)
    common = {
        "names": names,
        "shape": shape,
        "mass": mass,
        "chunks": chunks,
        **map_and_sign_fields(names, map_bins, map_min_count, sign_velocity_fraction),
        "fit_on": fit_on,
        "n_samples": source.n_samples,
        "sample_rate": source.sample_rate,
        "source": source.name,
        "mass_uncertainty": mass_uncertainty,
        "record": source.describe(),
        "fit_mass": bool(fit_mass),
        "restore_gain": bool(restore_gain),
    }
    if estimator == "smoother":
        return _smoother_plan(source, common, gains, test_frequency, estimator_options)
    if estimator != "observer":
        raise InputError(f"the streaming path runs the observer or the smoother, not {estimator!r}")
    if estimator_options:
        raise InputError("give the observer's options (test_frequency, gains, augmented) directly")
    return _observer_plan(source, common, chunk_size, test_frequency, gains, augmented)


def _smoother_plan(
    source: ArraySource, common: dict, gains, test_frequency, estimator_options
) -> StreamPlan:
    """The plan of the streamed smoother: its design (:func:`design_stream_smoother`) on
    the fields every plan shares (``common``); the observer's options refused."""
    if gains is not None or test_frequency is not None:
        raise InputError("gains and test_frequency are observer options, not the smoother's")
    design, low, band, gain = design_stream_smoother(
        source, estimator_options, restore_gain=common["restore_gain"]
    )
    return StreamPlan(
        gains=design,
        form=None,
        channels=design.channels,
        settle_samples=min(design.settle_samples, common["n_samples"] // 4),
        test_frequency=low,
        estimator="smoother",
        warnings=tuple(smoother_warnings(design, band)),
        band_gain=gain,
        **common,
    )


def _observer_plan(
    source: ArraySource, common: dict, chunk_size: int, test_frequency, gains, augmented
) -> StreamPlan:
    """The plan of the observer: its gains designed for ``test_frequency`` [Hz] (the force's
    highest test frequency read from the source when not given) or taken as given, corrected
    by the displacement and, when recorded, the velocity; on the fields ``common``."""
    outputs = ("displacement", "velocity") if source.has_velocity else ("displacement",)
    f_max = test_frequency or stream_frequency(source, chunk_size)
    design = observer_gains(
        f_max, source.sample_rate, augmented=augmented, outputs=outputs, gains=gains
    )
    channels = ("acceleration", *outputs)
    noise = observer_noise_levels(source.read, channels, source.n_samples, source.sample_rate)
    return StreamPlan(
        gains=design,
        form=filter_form(design),
        channels=channels,
        settle_samples=min(design.settle_samples, common["n_samples"] // 4),
        test_frequency=float(f_max),
        noise_levels=tuple(noise.items()),
        **common,
    )


# ----------------------------------------------------------------------------- passes
def chunk_states(
    source, plan: StreamPlan, index: int, state, force: bool = True, applied=None
) -> tuple:
    """Observer outputs and F_T of chunk ``index`` started from ``state`` (a copy is used).

    ``applied`` is the chunk's force F [N] when the caller has read it already.

    Returns
    -------
    states : ndarray, shape (n, n_states)
    ft : ndarray, shape (n,)
    end_state : ndarray, shape (n_states,)
    """
    start, stop = plan.chunks[index]
    u_ext, at_start, at_end = chunk_inputs(source, start, stop, plan.channels)
    end = np.array(state, dtype=float)
    states = filter_chunk(plan.form, u_ext, at_start, at_end, end, where=(source, start, stop))
    if not force:
        return states, None, end
    measured = u_ext[0, 2 : 2 + states.shape[0]]  # channels[0] is the acceleration
    ft = transmitted_chunk(source, plan.gains, start, stop, states, plan.mass, measured, applied)
    return states, ft, end


def velocity_extent(states, first: int, augmented: bool) -> np.ndarray:
    """[max |x'|, sum of bias, rows of bias] over rows from ``first`` of a chunk (no bias
    state: no bias rows, so the record's mean bias is null, as in memory)."""
    tail = states[first:]
    if tail.shape[0] == 0:
        return np.zeros(3)
    if not augmented:
        return np.array([float(np.max(np.abs(tail[:, 1]))), 0.0, 0.0])
    return np.array([float(np.max(np.abs(tail[:, 1]))), float(tail[:, 2].sum()), tail.shape[0]])


def pass_extent(source, plan, index, state) -> tuple:
    """Pass 1 on one chunk: (end state, velocity extent)."""
    states, _, end = chunk_states(source, plan, index, state, force=False)
    return end, velocity_extent(states, plan.first_row(index), plan.gains.augmented)


def pass_sums(source, plan, index, state, threshold, cached=None) -> FitSums:
    """Pass 2 on one chunk: the normal equations and data range of its used rows."""
    force = source.read("force", *plan.chunks[index])  # once: F_T and the inertia sums
    states, ft, _ = cached or chunk_states(source, plan, index, state, applied=force)
    first = plan.first_row(index)
    return chunk_sums(plan, states, ft, first, threshold, force, plan.chunks[index][0])


def pass_map(source, plan, index, state, threshold, coef, mean, edges, cached=None) -> tuple:
    """Pass 3 on one chunk: map cells and residual sums."""
    states, ft, _ = cached or chunk_states(source, plan, index, state)
    first, offset = plan.first_row(index), plan.chunks[index][0]
    return chunk_map(plan, states, ft, first, threshold, coef, mean, edges, offset)


def run_plan(
    source: ArraySource, plan: StreamPlan, *, cache_bytes: int = 0, workers: int = 1
) -> Identification:
    """The three passes over the chunks, in memory bounded by the chunk size.

    Parameters
    ----------
    source : ArraySource
        The record.
    plan : StreamPlan
        From :func:`plan_identification`.
    cache_bytes : int
        Keep the estimated states of pass 1 for passes 2 and 3 instead of recomputing
        them (same numbers) when the whole record needs at most this many bytes
        (32 per sample).  An in-memory record (numpy arrays) whose states fit is not
        walked chunk by chunk: :func:`forcestate.stream.spans.run_spans` runs every pass
        on one span per worker.
    workers : int
        Threads for passes 2 and 3 (the compiled kernels release the GIL); for an
        in-memory record, threads of every pass including the filter.
    """
    from concurrent.futures import ThreadPoolExecutor

    if plan.estimator == "smoother":
        return run_smoother_plan(source, plan, cache_bytes=cache_bytes)
    if in_memory(source, plan, cache_bytes) and not plan.fit_mass:
        return run_spans(source, plan, workers)
    state = initial_state(plan.form, source, plan.sample_rate, plan.channels, plan.gains.dd)
    starts, extents, cache = [], [], []
    for index in range(len(plan.chunks)):
        starts.append(state)
        keep = plan.n_samples * 32 <= cache_bytes
        states, ft, state = chunk_states(source, plan, index, state, force=keep)
        cache.append((states, ft, None) if keep else None)
        extents.append(velocity_extent(states, plan.first_row(index), plan.gains.augmented))
    if plan.fit_mass:
        return _observer_mass_fit(source, plan, starts, extents, cache)
    with ThreadPoolExecutor(max_workers=max(int(workers), 1)) as pool:
        return run_passes(
            plan,
            extents,
            lambda cut: pool.map(
                lambda i: pass_sums(source, plan, i, starts[i], cut, cache[i]), range(len(starts))
            ),
            lambda cut, coef, mean, edges: pool.map(
                lambda i: pass_map(source, plan, i, starts[i], cut, coef, mean, edges, cache[i]),
                range(len(starts)),
            ),
            n_chunks=len(plan.chunks),
            engine="chunked",
        )


def observer_rows(source, plan: StreamPlan, index: int, states) -> np.ndarray:
    """Raw rows [x, x', x'', F] of chunk ``index`` from its observer states (x'' = a_m plus
    the estimated bias, as :func:`forcestate.estimation.observer.run_observer`)."""
    start, stop = plan.chunks[index]
    acceleration = source.read("acceleration", start, stop)
    if plan.gains.augmented:
        acceleration = acceleration + states[:, 2]
    force = source.read("force", start, stop)
    return np.column_stack([states[:, 0], states[:, 1], acceleration, force])


def observer_pieces(source, plan: StreamPlan):
    """``pieces()``: (first sample, x [m], x' [m/s], x'' [m/s^2], F_T [N]) of every chunk
    in record order, the observer run anew at each call (the streamed term selection,
    :mod:`forcestate.stream.autoselect`)."""

    def pieces():
        state = initial_state(plan.form, source, plan.sample_rate, plan.channels, plan.gains.dd)
        for index, (start, _) in enumerate(plan.chunks):
            states, ft, state = chunk_states(source, plan, index, state)
            rows = observer_rows(source, plan, index, states)
            yield start, rows[:, 0], rows[:, 1], rows[:, 2], ft

    return pieces


def _observer_mass_fit(source, plan: StreamPlan, starts, extents, cache) -> Identification:
    """Passes 2 and 3 of a fitted mass (:mod:`forcestate.stream.massfit`) over the
    observer's chunks, their states kept (``cache``) or filtered again from ``starts``."""
    from forcestate.stream.massfit import band_of, mass_passes

    def pieces():
        for index in range(len(plan.chunks)):
            kept = cache[index]
            states = kept[0] if kept else chunk_states(source, plan, index, starts[index], False)[0]
            yield index, observer_rows(source, plan, index, states)

    def rows_range(index):
        start, stop = plan.chunks[index]
        return plan.first_row(index), stop - start

    sums_pass, map_pass = mass_passes(plan, pieces, rows_range, band_of(source, plan))
    return run_passes(
        plan, extents, sums_pass, map_pass, n_chunks=len(plan.chunks), engine="chunked"
    )


# options of forcestate.identify the streaming engine does not have: what each would need
IN_MEMORY_ONLY = {
    "covariance": "a choice of covariance (batch means on samples, HAC on the map)",
    "objective": "the displacement objective",
    "states": "given states",
    "uncertainty": "switching the uncertainty off",
}


def _refuse_in_memory_options(options: dict) -> None:
    """One-line :class:`InputError` for an option of :func:`forcestate.pipeline.identify`
    the streaming engine lacks (never a TypeError)."""
    for name in options:
        if name in IN_MEMORY_ONLY:
            raise InputError(
                f"the streaming engine does not support {IN_MEMORY_ONLY[name]} ({name}=); "
                "use forcestate.identify on the record in memory"
            )


def identify_stream(
    source, *, mass: float | None = None, terms="k1,b1", chunk_size=DEFAULT_CHUNK_SIZE, **options
):
    """Identify a joint from a record read chunk by chunk (observer or smoother states).

    Parameters
    ----------
    source : str, Path or ArraySource
        An HDF5 (``.h5``/``.hdf5``) or Zarr (``.zarr``) file with 1-D datasets
        ``force`` [N], ``acceleration`` [m/s^2], ``displacement`` [m] (``velocity``
        [m/s] optional) and a root attribute ``sample_rate`` [Hz]; or an
        :class:`ArraySource`.
    mass : float, optional
        Effective mass M [kg]; required unless ``fit_mass=True`` (an option), which
        identifies M with the coefficients on band-filtered rows as in memory
        (:mod:`forcestate.stream.massfit`; observer or smoother, not on Dask's observer).
    terms : str or sequence of str
        Term names (``"k1,b1,k3,f_f"``); every registered term but ``kappa``; or
        ``"auto"``: the terms chosen from the candidates (option ``library``, default
        :data:`forcestate.fit.selection.DEFAULT_LIBRARY`) by the streamed selection of
        :mod:`forcestate.stream.autoselect`, every shape parameter given in ``shape``.
    chunk_size : int
        Samples per chunk; memory is O(chunk_size), independent of the record length.
    **options
        ``shape`` (dict), ``test_frequency`` [Hz], ``gains``, ``augmented``, ``fit_on``,
        ``map_bins``, ``map_min_count``, ``sign_velocity_fraction``, ``mass_uncertainty``,
        as in :func:`forcestate.pipeline.identify`; ``estimator`` (``"observer"``, the default
        here, or ``"smoother"``, see :mod:`forcestate.stream.smoother`) with
        ``estimator_options`` for the smoother; ``cache_bytes`` (states kept between
        passes, default 64 MiB) and ``workers`` (threads, default 1) of :func:`run_plan`.

    Returns
    -------
    Identification
    """
    _refuse_in_memory_options(options)
    cache_bytes = int(options.pop("cache_bytes", DEFAULT_CACHE_BYTES))
    workers = int(options.pop("workers", 1))
    auto = isinstance(terms, str) and terms.strip() == "auto"
    library = options.pop("library", None)
    if library is not None and not auto:
        raise InputError("library is the candidates of terms='auto'; give terms='auto'")
    opened = not isinstance(source, ArraySource)
    record = open_source(source) if opened else source
    try:
        with single_threaded_blas():
            if auto:  # the candidates' plan, then the chosen terms' (stream.autoselect)
                from forcestate.stream.autoselect import identify_auto, library_of

                library = library_of(library)
                plan = plan_identification(
                    record, mass=mass, terms=library, chunk_size=chunk_size, **options
                )
                return identify_auto(
                    record,
                    plan,
                    library=library,
                    observer_pieces=observer_pieces,
                    fit=lambda chosen: run_plan(
                        record, chosen, cache_bytes=cache_bytes, workers=workers
                    ),
                )
            plan = plan_identification(
                record, mass=mass, terms=terms, chunk_size=chunk_size, **options
            )
            return run_plan(record, plan, cache_bytes=cache_bytes, workers=workers)
    finally:
        if opened:
            record.close()


def identify_arrays(
    force,
    acceleration,
    displacement,
    *,
    sample_rate,
    velocity=None,
    mass=None,
    terms="k1,b1",
    **options,
) -> Identification:
    """:func:`identify_stream` on SI arrays in memory (no design matrix is formed).

    Parameters
    ----------
    force, acceleration, displacement : ndarray, shape (n_samples,)
        [N], [m/s^2], [m].
    sample_rate : float
        fs [Hz].
    velocity : ndarray, shape (n_samples,), optional
        [m/s].
    mass : float, optional
        M [kg] (or ``fit_mass=True``).
    terms, **options
        As :func:`identify_stream` (with ``chunk_size``).
    """
    source = ArraySource(sample_rate, force, acceleration, displacement, velocity)
    return identify_stream(source, mass=mass, terms=terms, **options)
