"""Streaming identification with the Kalman/RTS smoother (``estimator="smoother"``).

The smoother is streamed by :func:`forcestate.estimation.smoother.smooth_chunks`, which
reads the chunks forward (filter states at the chunk boundaries) and then in reverse,
yielding the smoothed chunks last-to-first.  The map sums and the normal equations are
order-independent, so the reverse order changes only rounding.  As in the observer path
(:func:`forcestate.stream.run_plan`) three reductions are needed: max |x'| of the rows
past the start-up and before the end transient (the friction threshold, with the
smoother's velocity noise floor 3 x std as in :func:`fit.linear.sample_mask`), then the
normal equations and data range, then the map and the exact residual sums.  When the
states of the whole record fit in ``cache_bytes`` (24 bytes a sample) the smoother runs
once and the later reductions read the cache; otherwise it runs once per reduction.

The gains are designed as :func:`estimation.smoother.smoother_states` designs them: the
lowest test frequency of the force spectrum sets the bias/drift frequencies, the noise
floors and the jerk intensity come from :func:`estimation.smoother.design_smoother`.
Records of up to ``EXACT_SPECTRUM_LIMIT`` samples are read whole for this design (the
result then equals :func:`forcestate.pipeline.identify` with ``estimator="smoother"``);
longer records are designed from their middle ``EXACT_SPECTRUM_LIMIT`` samples.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from forcestate.errors import InputError
from forcestate.estimation.smoother import (
    BAND_FRACTION,
    CHANNELS,
    SMOOTHER_OPTIONS,
    design_smoother,
    lowest_test_frequency,
    power_frequency,
    smooth_chunks,
)
from forcestate.fit.linear import NOISE_MULTIPLE
from forcestate.stream.result import edges_of
from forcestate.stream.source import (
    EXACT_SPECTRUM_LIMIT,
    empty_sums,
    initial_fit,
    map_of_chunk,
    sums_of_chunk,
)


class ChunkReader(Sequence):
    """The chunks of a source as dicts of channel arrays, read when indexed.

    Parameters
    ----------
    source : ArraySource
        The record.
    chunks : tuple of (int, int)
        Sample ranges.
    channels : tuple of str
        Channels read into each chunk's dict.
    """

    def __init__(self, source, chunks, channels):
        self.source, self.chunks, self.channels = source, chunks, tuple(channels)

    def __len__(self) -> int:
        return len(self.chunks)

    def __getitem__(self, index: int) -> dict:
        start, stop = self.chunks[index]
        return {name: self.source.read(name, start, stop) for name in self.channels}


def design_stream_smoother(source, estimator_options: dict | None = None) -> tuple:
    """Smoother gains for a streamed record, as the in-memory adapter designs them.

    Parameters
    ----------
    source : ArraySource
        The record.
    estimator_options : dict, optional
        ``noise_std``, ``jerk_intensity``, ``bias_frequency`` [Hz], ``drift_frequency``
        [Hz], ``band_frequency`` [Hz], ``jerk_method`` as in
        :func:`estimation.smoother.smoother_states`.

    Returns
    -------
    gains : SmootherGains
    lowest_frequency : float
        Frequency below which 1 % of the force power lies [Hz].
    """
    options = dict(estimator_options or {})
    unknown = sorted(set(options) - set(SMOOTHER_OPTIONS))
    if unknown:
        raise InputError(f"unknown smoother option(s) {', '.join(unknown)}")
    n = source.n_samples
    lo = max(0, (n - EXACT_SPECTRUM_LIMIT) // 2)
    hi = min(n, lo + EXACT_SPECTRUM_LIMIT)
    present = [name for name in CHANNELS if name in source.arrays]
    channels = {name: source.read(name, lo, hi) for name in present}
    force = source.read("force", lo, hi)
    low = lowest_test_frequency(force, source.sample_rate)
    band = options.get("band_frequency") or power_frequency(
        force, source.sample_rate, BAND_FRACTION
    )
    gains = design_smoother(
        source.sample_rate,
        noise_std=options.get("noise_std"),
        jerk_intensity=options.get("jerk_intensity"),
        bias_frequency=options.get("bias_frequency") or 0.1 * low,
        drift_frequency=options.get("drift_frequency") or 0.25 * low,
        band_frequency=band,
        jerk_method=options.get("jerk_method", "gcv"),
        **channels,
    )
    return gains, float(low)


def smoother_warnings(gains) -> list:
    """The data warning the in-memory smoother adapter gives (drift high-pass)."""
    if gains.drift_frequency is None:
        return []
    return [
        f"no displacement channel: the mean {'/'.join(gains.channels)} was removed "
        f"and the states are high-passed at {gains.drift_frequency:.4g} Hz "
        "(-6 dB, zero phase); motion below that frequency is lost"
    ]


def used_range(plan, index: int) -> tuple:
    """Rows lo:hi of chunk ``index`` past the start-up and before the end transient."""
    start, stop = plan.chunks[index]
    settle = plan.settle_samples
    lo = min(max(settle - start, 0), stop - start)
    hi = max(min(plan.n_samples - settle - start, stop - start), lo)
    return lo, hi


def smoothed_chunks(source, plan):
    """(index, states (n, 2) of x [m] and x' [m/s], F_T [N], F [N], bias sum) last-to-first."""
    reader = ChunkReader(source, plan.chunks, plan.gains.channels)
    for index, estimate in smooth_chunks(plan.gains, reader):
        start, stop = plan.chunks[index]
        states = np.column_stack([estimate["displacement"], estimate["velocity"]])
        force = source.read("force", start, stop)
        ft = force - plan.mass * estimate["acceleration"]
        if not np.isfinite(ft).all() or not np.isfinite(states).all():
            raise InputError("the record contains non-finite values (NaN or inf)")
        lo, hi = used_range(plan, index)
        bias = estimate.get("bias")
        bias_sum = float(bias[lo:hi].sum()) if bias is not None else 0.0
        yield index, states, ft, force, bias_sum


def run_smoother_plan(source, plan, *, cache_bytes: int = 0):
    """The smoother passes of a plan; returns the reduced pieces of :func:`stream.finish`.

    Returns
    -------
    vmax : float
        max |x'| over the used range [m/s].
    mean_bias : float
        Mean smoothed accelerometer bias over it [m/s^2] (nan without the bias state).
    sums : FitSums
    coef : ndarray, shape (n_terms,)
    cells, resid : ndarray
        Map and residual sums (see :func:`forcestate.stream.kernels._map_and_residual`).
    """
    keep = plan.n_samples * 24 <= cache_bytes
    cache = {}
    vmax, bias_total, rows = 0.0, 0.0, 0
    for index, states, ft, _, bias_sum in smoothed_chunks(source, plan):
        lo, hi = used_range(plan, index)
        if hi > lo:
            vmax = max(vmax, float(np.max(np.abs(states[lo:hi, 1]))))
        bias_total += bias_sum
        rows += hi - lo
        if keep:
            cache[index] = (states, ft)
    mean_bias = bias_total / rows if rows and plan.gains.bias_state else float("nan")
    threshold = 0.0
    if plan.sign_fraction is not None:
        threshold = max(plan.sign_fraction * vmax, NOISE_MULTIPLE * plan.gains.std["velocity"])

    def chunks():
        """(index, states, F_T, F or None when the states were kept) of every chunk."""
        if keep:
            yield from ((i, *cache[i], None) for i in sorted(cache, reverse=True))
        else:  # smoothed again: the force it read comes along
            yield from ((i, s, ft, f) for i, s, ft, f, _ in smoothed_chunks(source, plan))

    sums = empty_sums(plan.names)
    for index, states, ft, force in chunks():
        lo, hi = used_range(plan, index)
        if force is None:
            start = plan.chunks[index][0]
            force = source.read("force", start, start + hi)
        args = (lo, threshold, plan.names, plan.shape, force[:hi])
        part = sums_of_chunk(states[:hi], ft[:hi], *args)
        sums = sums.merged(part)
    coef, mean = initial_fit(sums)
    edges = edges_of(plan, sums)
    cells, resid = 0.0, 0.0
    for index, states, ft, _ in chunks():
        lo, hi = used_range(plan, index)
        c, r = map_of_chunk(
            states[:hi],
            ft[:hi],
            lo,
            threshold,
            plan.names,
            plan.shape,
            coef,
            mean,
            edges,
            plan.fit_on == "map",
            offset=plan.chunks[index][0],
        )
        cells, resid = cells + c, resid + r
    return vmax, mean_bias, sums, coef, cells, resid
