"""Streaming and distributed identification: records larger than memory.

``chunked``      the three-pass streaming identification (:func:`identify_stream`,
                 :func:`identify_arrays`) in memory bounded by the chunk size
``spans``        in-memory records: every pass on one span per thread, states kept
``observer_kernels``  compiled (numba) observer recursion with carried state
``kernels``      compiled basis, F_T, normal-equation and map kernels
``source``       chunk sources (HDF5, Zarr, arrays), the filter form, :class:`FitSums`
``mapped``       HDF5/Zarr records opened by the in-memory reader's rules, unread
``checks``       the in-memory reader's checks on a record read in spans
``result``       the final solve into :class:`forcestate.identification.Identification`
``smoother``     the Kalman/RTS smoother streamed forward and back
``massfit``      a fitted mass: the in-memory band filter on overlapping chunk windows
``distributed``  Dask: a batch of records, or one record in chunks (optional extra)
"""

from forcestate.stream.chunked import (
    DEFAULT_CACHE_BYTES,
    DEFAULT_CHUNK_SIZE,
    TERM_CODES,
    ArraySource,
    FitSums,
    StreamPlan,
    StreamStatistics,
    combine_extents,
    edges_of,
    empty_sums,
    finish,
    identify_arrays,
    identify_stream,
    initial_fit,
    initial_state,
    open_source,
    pass_extent,
    pass_map,
    pass_sums,
    plan_identification,
    run_plan,
    threshold_of,
)
from forcestate.stream.kernels import basis_rows

__all__ = [
    "DEFAULT_CACHE_BYTES",
    "DEFAULT_CHUNK_SIZE",
    "TERM_CODES",
    "ArraySource",
    "FitSums",
    "StreamPlan",
    "StreamStatistics",
    "basis_rows",
    "combine_extents",
    "edges_of",
    "empty_sums",
    "finish",
    "identify_arrays",
    "identify_stream",
    "initial_fit",
    "initial_state",
    "open_source",
    "pass_extent",
    "pass_map",
    "pass_sums",
    "plan_identification",
    "run_plan",
    "threshold_of",
]
