"""Dask execution: many records in parallel, and one large record in parallel chunks.

Dask is optional (``pip install forcestate[dask]``); this module imports it only
when a function runs, so ``import forcestate`` works without it.

Batch mode (:func:`identify_batch`): one ``dask.delayed`` task per record runs
:func:`forcestate.stream.identify_stream`; the per-record sufficient statistics
(:class:`forcestate.stream.FitSums`) are reduced into a pooled fit of all records.

One large record (:func:`identify_dask`): the record is a set of ``dask.array``
chunks and the estimation filter's state is carried between them exactly by three
passes over the linear recursion

1. per-chunk zero-state runs, each returning only its final filter delays;
2. a serial scan of those small boundary states on the client,
   S_{c+1} = T^{L_c} S_c + Z_c (T the delay-transition matrix of the filter, L_c the
   chunk length, Z_c the zero-state end state), plus the free response of the
   initial state while it lasts;
3. per-chunk runs from the corrected start states S_c, which then reduce the
   velocity range, the normal equations and the map/residual sums, as
   :func:`forcestate.stream.run_plan` does serially.

The results equal the in-memory path to a relative 1e-9 (``tests/test_distributed.py``).
"""

from __future__ import annotations

import logging
from contextlib import contextmanager
from dataclasses import dataclass, replace

import numpy as np

from forcestate.errors import InputError
from forcestate.fit.uncertainty import Uncertainty, batch_means_from_sums
from forcestate.identification import Identification
from forcestate.model import passivity_warnings
from forcestate.stream import (
    DEFAULT_CACHE_BYTES,
    DEFAULT_CHUNK_SIZE,
    ArraySource,
    FitSums,
    StreamPlan,
    identify_stream,
    initial_state,
    open_source,
    pass_extent,
    pass_map,
    pass_sums,
    plan_identification,
    run_plan,
)
from forcestate.stream.mapped import record_source
from forcestate.stream.observer_kernels import carried_starts
from forcestate.stream.passes import run_passes

ROLES = ("force", "acceleration", "displacement", "velocity")


def _dask():
    try:
        import dask
        import dask.array
    except ImportError:
        raise InputError(
            "the Dask engine needs the optional extra: pip install 'forcestate[dask]'"
        ) from None
    return dask


def map_tasks(function, arguments, **keywords) -> list:
    """``function(*args, **keywords)`` for every ``args`` tuple, one ``dask.delayed`` task
    each, computed together: on the active ``distributed`` client when there is one
    (:func:`connect`), else on Dask's threads in this process.  Results in order."""
    dask = _dask()
    tasks = [dask.delayed(function)(*args, **keywords) for args in arguments]
    return list(dask.compute(*tasks))


class WindowSource(ArraySource):
    """Samples lo:hi of a longer record, addressed by their global indices."""

    def __init__(self, sample_rate, n_samples, lo, windows: dict, name=""):
        self.sample_rate = float(sample_rate)
        self.n_samples = int(n_samples)
        self.lo = int(lo)
        self.arrays = windows
        self.name = name

    def read(self, role: str, start: int, stop: int) -> np.ndarray:
        return np.asarray(self.arrays[role][start - self.lo : stop - self.lo], dtype=float)


def _window(plan: StreamPlan, index: int, *blocks) -> WindowSource:
    lo = max(plan.chunks[index][0] - 2, 0)
    roles = [r for r in ROLES if r in ("force", *plan.channels)]
    return WindowSource(
        plan.sample_rate, plan.n_samples, lo, dict(zip(roles, blocks, strict=True)), plan.source
    )


def _zero_state_end(plan, index, *blocks) -> np.ndarray:
    source = _window(plan, index, *blocks)
    state = np.zeros(plan.form.n_delays + plan.form.ad.shape[0] + 2)
    end, _ = pass_extent(source, plan, index, state)
    return end[: plan.form.n_delays]


def _task_extent(plan, index, state, *blocks):
    return pass_extent(_window(plan, index, *blocks), plan, index, state)[1]


def _task_sums(plan, index, state, threshold, *blocks):
    return pass_sums(_window(plan, index, *blocks), plan, index, state, threshold)


def _task_map(plan, index, state, threshold, coef, mean, edges, *blocks):
    return pass_map(_window(plan, index, *blocks), plan, index, state, threshold, coef, mean, edges)


def scan_states(plan: StreamPlan, first_state: np.ndarray, zero_ends) -> list:
    """Exact start state of every chunk from the zero-state chunk ends (pass 2 of 3)."""
    return carried_starts(plan.form, plan.chunks[:-1], first_state, zero_ends[:-1])


def _channel_arrays(source, chunk_size: int) -> dict:
    dask = _dask()
    return {
        role: dask.array.from_array(source.arrays[role], chunks=chunk_size)
        for role in ROLES
        if role in source.arrays
    }


def identify_dask(
    source,
    *,
    mass: float | None = None,
    terms="k1,b1",
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    **options,
) -> Identification:
    """Identify one record as parallel ``dask.array`` chunks with exactly carried filter state.

    Parameters
    ----------
    source : str, Path or ArraySource
        An HDF5/Zarr record (see :func:`forcestate.stream.open_source`) or arrays.
    mass : float, optional
        Effective mass M [kg], or ``fit_mass=True``: the observer's chunks then run the
        band-filtered passes of :mod:`forcestate.stream.massfit` as Dask tasks, each
        reading the chunks of its filter window.
    terms : str or sequence of str
        Term names.
    chunk_size : int
        Samples per chunk (and per ``dask.array`` block).
    **options
        As :func:`forcestate.stream.identify_stream`.  Computation uses the active
        Dask scheduler (a ``distributed.Client`` when one is running).  With
        ``estimator="smoother"`` the record is streamed serially on the client
        (:func:`forcestate.stream.run_plan`; the smoother's backward pass runs
        over the whole record), keeping ``cache_bytes`` of states (default 64 MiB).

    Returns
    -------
    Identification
    """
    if isinstance(terms, str) and terms.strip() == "auto":
        raise InputError(
            "term selection reads the chunks in order and does not run on Dask; "
            "use identify_stream (terms='auto')"
        )
    cache_bytes = int(options.pop("cache_bytes", DEFAULT_CACHE_BYTES))
    dask = _dask()
    opened = not isinstance(source, ArraySource)
    record = open_source(source) if opened else source
    try:
        plan = plan_identification(record, mass=mass, terms=terms, chunk_size=chunk_size, **options)
        if plan.estimator == "smoother":  # a forward-backward recursion: streamed serially
            return run_plan(record, plan, cache_bytes=cache_bytes)
        arrays = _channel_arrays(record, chunk_size)
        roles = [r for r in ROLES if r in ("force", *plan.channels)]
        first = initial_state(plan.form, record, plan.sample_rate, plan.channels, plan.gains.dd)
        blocks = []
        for start, stop in plan.chunks:
            lo, hi = max(start - 2, 0), min(stop + 2, plan.n_samples)
            blocks.append([arrays[role][lo:hi] for role in roles])
        delayed = dask.delayed
        zero_ends = dask.compute(
            *[delayed(_zero_state_end)(plan, i, *b) for i, b in enumerate(blocks)]
        )
        starts = scan_states(plan, first, list(zero_ends))
        extents = dask.compute(
            *[delayed(_task_extent)(plan, i, starts[i], *b) for i, b in enumerate(blocks)]
        )
        if plan.fit_mass:
            return _dask_mass_fit(record, plan, blocks, starts, extents)
        return run_passes(
            plan,
            extents,
            lambda cut: dask.compute(
                *[delayed(_task_sums)(plan, i, starts[i], cut, *b) for i, b in enumerate(blocks)]
            ),
            lambda cut, coef, mean, edges: dask.compute(
                *[
                    delayed(_task_map)(plan, i, starts[i], cut, coef, mean, edges, *b)
                    for i, b in enumerate(blocks)
                ]
            ),
            n_chunks=len(plan.chunks),
            engine="dask",
        )
    finally:
        if opened:
            record.close()


def _task_mass(plan, band, index, cut, solved, window_starts, *blocks):
    """Pass 2 (``solved`` None) or 3 (``solved`` = (coef, mean, edges)) of a fitted mass on
    chunk ``index``: the observer run over the chunks of its filter window from their exact
    start states, the window filtered (:func:`forcestate.stream.massfit.chunk_pass`)."""
    from forcestate.stream.chunked import chunk_states, observer_rows
    from forcestate.stream.massfit import chunk_cells, chunk_pass, chunk_sums, window_span

    first, last = window_span(plan, band, index)
    k = len(blocks) // (last - first + 1)
    raws = {}
    for n, j in enumerate(range(first, last + 1)):
        source = _window(plan, j, *blocks[n * k : (n + 1) * k])
        states = chunk_states(source, plan, j, window_starts[n], force=False)[0]
        raws[j] = observer_rows(source, plan, j, states)
    start = plan.chunks[index][0]

    def rows_range(j):
        return plan.first_row(j), plan.chunks[j][1] - plan.chunks[j][0]

    raw, filtered, used = chunk_pass(plan, band, index, raws, rows_range, cut)
    if solved is None:
        return chunk_sums(plan, raw, filtered, used, start)
    coef, mean, edges = solved
    return chunk_cells(plan, raw, filtered, used, coef, mean, edges, start)


def _dask_mass_fit(record, plan, blocks, starts, extents) -> Identification:
    """Passes 2 and 3 of a fitted mass, one Dask task a chunk reading its window's chunks
    (:mod:`forcestate.stream.massfit`), through :func:`forcestate.stream.passes.run_passes`."""
    from forcestate.stream.massfit import band_of, window_span

    dask = _dask()
    band = band_of(record, plan)

    def run(cut, solved):
        tasks = []
        for i in range(len(plan.chunks)):
            first, last = window_span(plan, band, i)
            window = range(first, last + 1)
            flat = [block for j in window for block in blocks[j]]
            window_starts = [starts[j] for j in window]
            tasks.append(dask.delayed(_task_mass)(plan, band, i, cut, solved, window_starts, *flat))
        return dask.compute(*tasks)

    return run_passes(
        plan,
        extents,
        lambda cut: run(cut, None),
        lambda cut, coef, mean, edges: run(cut, (coef, mean, edges)),
        n_chunks=len(plan.chunks),
        engine="dask",
    )


@dataclass(frozen=True)
class BatchIdentification:
    """Per-record identifications and the pooled fit of all records.

    Attributes
    ----------
    records : tuple of Identification
        One result per input record, in input order.
    pooled : FitSums
        The records' sufficient statistics added together.
    coefficients : dict of str to float
        The pooled least-squares coefficients (SI units of each term).
    condition_number : float
        Condition number of the pooled column-scaled design.
    uncertainty : Uncertainty or None
        Batch-means uncertainty of the pooled coefficients over every record's batches
        (None when a record was fitted on the map).
    warnings : tuple of str
        Warnings about the pooled fit: its negative coefficients
        (:func:`forcestate.model.passivity_warnings`; each record's own are in its
        ``warnings``).
    """

    records: tuple[Identification, ...]
    pooled: FitSums
    coefficients: dict[str, float]
    condition_number: float
    uncertainty: Uncertainty | None = None
    warnings: tuple[str, ...] = ()

    @property
    def model(self):
        """The pooled coefficients as an :class:`forcestate.model.IdentifiedModel` (the
        records' mass and given shape values; standard errors when estimated)."""
        from forcestate.model import IdentifiedModel, Parameter
        from forcestate.terms import unit_of

        first = self.records[0].model
        parameters = {}
        for name, value in self.coefficients.items():
            stderr = ci95 = None
            if self.uncertainty is not None:
                stderr, ci95 = self.uncertainty.of(name)
            parameters[name] = Parameter(name, value, unit_of(name), stderr, ci95)
        for name, parameter in first.parameters.items():  # the shape values, as given
            parameters.setdefault(name, parameter)
        return IdentifiedModel(first.mass, parameters, tuple(self.coefficients))

    def to_dict(self) -> dict:
        from forcestate.terms import unit_of

        parameters = {}
        for name, value in self.coefficients.items():
            parameters[name] = {"value": value, "unit": unit_of(name)}
            if self.uncertainty is not None:
                stderr, ci95 = self.uncertainty.of(name)
                parameters[name].update(stderr=stderr, ci95=list(ci95))
        pooled = {
            "parameters": parameters,
            "n_used": self.pooled.n_used,
            "condition_number": self.condition_number,
        }
        if self.uncertainty is not None:
            pooled["uncertainty"] = self.uncertainty.to_dict()
        pooled["warnings"] = list(self.warnings)
        return {"records": [r.to_dict() for r in self.records], "pooled": pooled}

    def summary(self) -> str:
        lines = [f"{len(self.records)} records, {self.pooled.n_used} samples pooled"]
        for name, value in self.coefficients.items():
            values = [r.model.values()[name] for r in self.records]
            se = f" +- {self.uncertainty.of(name)[0]:.3g}" if self.uncertainty else ""
            lines.append(
                f"{name:<8} pooled {value:14.6g}{se}   per record "
                f"{min(values):.6g} .. {max(values):.6g}"
            )
        if self.uncertainty is not None:
            lines.append(self.uncertainty.summary())
        lines += [f"warning: pooled: {message}" for message in self.warnings]
        for number, record in enumerate(self.records, start=1):  # each record's own warnings
            where = f"record {number} ({record.recording.source})"
            lines += [f"warning: {where}: {message}" for message in record.warnings]
        return "\n".join(lines)


def _identify_record(source, read_options, **options) -> Identification:
    """One record of a batch, opened (and read) where the task runs."""
    if isinstance(source, ArraySource):
        return identify_stream(source, **options)
    record = record_source(source, read_options)
    try:
        return identify_stream(record, **options)
    finally:
        record.close()


def identify_batch(
    sources,
    *,
    mass: float,
    terms="k1,b1",
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    read_options: dict | None = None,
    **options,
) -> BatchIdentification:
    """Identify many records in parallel (one ``dask.delayed`` task each) and pool them.

    Parameters
    ----------
    sources : sequence of str, Path or ArraySource
        The records: HDF5/Zarr files in the streaming layout (read chunk by chunk), any
        other readable file (read whole in its task, see
        :func:`forcestate.stream.mapped.record_source`), or sources.
    mass, terms, chunk_size, **options
        As :func:`forcestate.stream.identify_stream`; the same for every record.
    read_options : dict, optional
        Keyword arguments of :func:`forcestate.io.read_recording` (channel map,
        channels, format, strict, sample_rate) for the files read whole.

    Returns
    -------
    BatchIdentification
    """
    dask = _dask()
    sources = list(sources)
    if not sources:
        raise InputError("no records to identify")
    if options.get("fit_mass"):
        raise InputError("batch pools records fitted with a given mass; fit_mass is per record")
    tasks = [
        dask.delayed(_identify_record)(
            source, read_options, mass=mass, terms=terms, chunk_size=chunk_size, **options
        )
        for source in sources
    ]
    records = dask.compute(*tasks)
    pooled = records[0].statistics.fit_sums
    for record in records[1:]:
        pooled = pooled.merged(record.statistics.fit_sums)
    coefficients, singular = pooled.solve()
    condition = float(singular[0] / singular[-1]) if singular[-1] > 0 else float("inf")
    errors = None
    if all(record.statistics.batches is not None for record in records):
        # every record's batches at the pooled coefficients (each record cut into its own)
        scores = np.vstack(
            [record.statistics.batches.scores_at(coefficients) for record in records]
        )
        errors = batch_means_from_sums(
            pooled.gram,
            scores,
            coefficients,
            pooled.names,
            n_used=pooled.n_used,
            n_total=sum(record.recording.n_samples for record in records),
        )
    batch = BatchIdentification(
        tuple(records),
        pooled,
        dict(zip(pooled.names, (float(c) for c in coefficients), strict=True)),
        condition,
        errors,
    )  # each record's negative coefficients are its own warnings (stream.result.finish)
    return replace(batch, warnings=tuple(passivity_warnings(batch.model)))


QUIET_LOGGERS = "distributed"  # this logger and its children, while connect() holds a client


@contextmanager
def quiet_distributed_logs():
    """While inside, the ``distributed`` loggers print only CRITICAL records.

    A task that fails on bad input (a NaN in a channel, a too-short record) raises its
    one-line :class:`InputError` in this process; the workers would log it first with
    their traceback ("Compute Failed") and warn about the tasks cancelled after it.
    Every level changed here is restored on leaving.
    """
    manager = logging.Logger.manager
    names = [QUIET_LOGGERS] + [
        name
        for name, logger in list(manager.loggerDict.items())
        if name.startswith(QUIET_LOGGERS + ".")
        and isinstance(logger, logging.Logger)
        and logger.level != logging.NOTSET  # the others inherit the parent's level
    ]
    loggers = [logging.getLogger(name) for name in names]
    levels = [logger.level for logger in loggers]
    for logger in loggers:
        logger.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        for logger, level in zip(loggers, levels, strict=True):
            logger.setLevel(level)


def _malformed(address: str, exc: Exception) -> InputError:
    return InputError(
        f"not a Dask scheduler address: {address!r} ({exc}); give HOST:PORT or tcp://HOST:PORT"
    )


def check_address(scheduler_address: str) -> None:
    """Refuse, naming it, a scheduler address that does not parse (no port, an unknown
    scheme), without connecting to it (InputError)."""
    _dask()
    try:
        from distributed.comm.addressing import get_address_host_port, parse_address
        from distributed.comm.registry import get_backend
    except ImportError:
        raise InputError("--dask needs dask.distributed: pip install 'forcestate[dask]'") from None
    try:
        scheme, _ = parse_address(scheduler_address)
        get_backend(scheme)  # an unknown scheme
        if scheme != "inproc":  # an in-process scheduler's address has no port
            get_address_host_port(scheduler_address)
    except ValueError as exc:
        raise _malformed(scheduler_address, exc) from None


@contextmanager
def _scheduler_config_kept_on_failure():
    """Restore dask's ``scheduler`` setting when the body raises: a ``Client`` that fails to
    connect has already made itself the default scheduler, and every later
    ``dask.compute`` in the process would ask for that absent client."""
    import dask

    missing = object()
    before = dask.config.config.get("scheduler", missing)
    try:
        yield
    except BaseException:
        if before is missing:
            dask.config.config.pop("scheduler", None)
        else:
            dask.config.config["scheduler"] = before
        raise


# the scheduler's HTTP server (health and metrics routes; no dashboard) on a free
# loopback port: its default, 8787, may be taken and bind on every interface
LOCAL_HTTP_ADDRESS = "127.0.0.1:0"


@contextmanager
def connect(scheduler_address: str | None):
    """A ``distributed.Client`` for an address (``None``/empty: a local 2-worker cluster),
    as a context: ``with connect(address) as client: ...``.

    Leaving the context closes the client and the local cluster.  While inside, the
    ``distributed`` loggers are quiet (:func:`quiet_distributed_logs`): a task's failure
    reaches the caller as its own exception, not as worker log lines on stderr.  The local
    cluster runs no dashboard, and its scheduler's HTTP server listens on a free loopback
    port (never 8787, which another cluster may hold).

    Raises
    ------
    InputError
        The address is malformed (no port, an unknown scheme) or the scheduler cannot be
        reached, naming the address; or distributed is not installed.
    """
    _dask()
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise InputError("--dask needs dask.distributed: pip install 'forcestate[dask]'") from None
    with quiet_distributed_logs():
        if scheduler_address:
            check_address(scheduler_address)
            try:
                with _scheduler_config_kept_on_failure():
                    client = Client(scheduler_address, timeout=10)
            except ValueError as exc:  # parsing: "missing port number", "unknown address scheme"
                raise _malformed(scheduler_address, exc) from None
            except TypeError as exc:  # a scheme this installation cannot use (tls without
                # a TLS configuration, ucx without its package)
                raise InputError(
                    f"cannot connect to the Dask scheduler {scheduler_address!r} "
                    f"with this installation's configuration ({exc})"
                ) from None
            except OSError as exc:
                raise InputError(
                    f"cannot reach the Dask scheduler {scheduler_address}: {exc}"
                ) from None
            with client:
                yield client
            return
        cluster = LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=False,
            dashboard_address=LOCAL_HTTP_ADDRESS,
            scheduler_kwargs={"dashboard": False},
        )
        with cluster, Client(cluster) as client:
            yield client
