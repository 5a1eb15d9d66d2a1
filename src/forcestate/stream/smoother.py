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
from forcestate.estimation.observer_noise import middle_segment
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
from forcestate.forcemap import transmitted_force
from forcestate.stream.layout import refuse_non_finite
from forcestate.stream.passes import chunk_map, chunk_sums, run_passes
from forcestate.stream.source import (
    EXACT_SPECTRUM_LIMIT,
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
        chunk = {name: self.source.read(name, start, stop) for name in self.channels}
        with np.errstate(over="ignore", invalid="ignore"):  # one reduction per channel
            finite = all(np.isfinite(np.add.reduce(values)) for values in chunk.values())
        if not finite and not all(np.isfinite(values).all() for values in chunk.values()):
            refuse_non_finite(self.source, start, stop)  # naming the file, channel, sample
        return chunk


def stream_band_gain(channels: dict, gains, sample_rate: float):
    """The in-band gain to restore (:func:`forcestate.fit.consistency.band_gain`) from the
    raw motion channels the design read (the whole record up to ``EXACT_SPECTRUM_LIMIT``
    samples, as in memory; else its middle), or None."""
    from types import SimpleNamespace

    from forcestate.fit.consistency import CHANNELS as GAIN_CHANNELS
    from forcestate.fit.consistency import band_gain
    from forcestate.identification import StateSummary

    raw = SimpleNamespace(**{name: channels.get(name) for name in GAIN_CHANNELS})
    smoothed = StateSummary("smoother", tuple(gains.channels), sample_rate, 0, None, gains)
    return band_gain(raw, smoothed)


def design_stream_smoother(
    source, estimator_options: dict | None = None, restore_gain: bool = False
) -> tuple:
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
    band_frequency : float
        Upper end of the excitation band [Hz] (given, or 99.9 % of the force power).
    gain : BandGain or None
        With ``restore_gain``, the in-band gain to divide out (:func:`stream_band_gain`).
    """
    options = dict(estimator_options or {})
    unknown = sorted(set(options) - set(SMOOTHER_OPTIONS))
    if unknown:
        raise InputError(f"unknown smoother option(s) {', '.join(unknown)}")
    n = source.n_samples
    lo, hi = middle_segment(n, EXACT_SPECTRUM_LIMIT)
    present = [name for name in CHANNELS if name in source.arrays]
    channels = {name: source.read(name, lo, hi) for name in present}
    force = source.read("force", lo, hi)
    if not all(np.isfinite(values).all() for values in (force, *channels.values())):
        refuse_non_finite(source, lo, hi)  # the designed-on samples, named as a pass names them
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
    gain = stream_band_gain(channels, gains, source.sample_rate) if restore_gain else None
    return gains, float(low), float(band), gain


def used_range(plan, index: int) -> tuple:
    """Rows lo:hi of chunk ``index`` past the start-up and before the end transient."""
    start, stop = plan.chunks[index]
    settle = plan.settle_samples
    lo = min(max(settle - start, 0), stop - start)
    hi = max(min(plan.n_samples - settle - start, stop - start), lo)
    return lo, hi


RESTORED = ("displacement", "velocity", "acceleration")


def _after(head: np.ndarray, tail: np.ndarray, stop: int, n: int) -> np.ndarray:
    """The two samples after a piece ending at ``stop`` of an ``n``-sample record: the
    record's (``head``, the first ones after it, as many as there are) and past its end
    the odd reflection :func:`forcestate.fit.consistency.restore_states` pads with
    (``tail``: the record's last three samples)."""
    reflected = 2.0 * tail[-1] - tail[[-2, -3]]
    return np.concatenate([head, reflected])[:2] if stop < n else reflected


def restored_chunks(pieces, chunks, gain, sample_rate: float):
    """The smoothed chunks (yielded last-to-first) with the in-band gain divided out.

    Each chunk's x, x', x'' go through the FIR of
    :func:`forcestate.fit.consistency.restore_states` with two samples of the smoothed
    record either side (the neighbouring chunks', or the odd reflection at a record end),
    so the chunks join into the in-memory restoration of the whole record, sample for
    sample.  A chunk is given out once the chunk before it is smoothed (one chunk held).

    Parameters
    ----------
    pieces : iterable of (int, dict)
        (index, estimate) from :func:`forcestate.estimation.smoother.smooth_chunks`.
    chunks : tuple of (int, int)
        The plan's sample ranges (every one but the last at least 3 samples).
    gain : BandGain
        The designed gain (:func:`forcestate.fit.consistency.band_gain`).
    sample_rate : float
        fs [Hz].
    """
    from forcestate.fit.consistency import restore_piece

    n = chunks[-1][1]
    held = None  # (index, estimate) waiting for the two samples before it
    head = {name: np.zeros(0) for name in RESTORED}  # the samples after the held chunk
    tail = {name: np.zeros(0) for name in RESTORED}  # the record's last three samples

    def release(index, estimate, before_of):
        stop = chunks[index][1]
        out = dict(estimate)
        for name in RESTORED:
            raw = estimate[name]
            after = _after(head[name], tail[name], stop, n)
            out[name] = restore_piece(raw, gain, sample_rate, before_of(name), after)
            head[name] = np.concatenate([raw[:2], head[name]])[:2]
        return index, out

    for index, estimate in pieces:
        for name in RESTORED:
            if tail[name].size < 3:
                tail[name] = np.concatenate([estimate[name], tail[name]])[-3:]
        if held is not None:
            yield release(*held, lambda name, e=estimate: e[name][-2:])
        held = (index, estimate)
    if held is not None:  # the first chunk: the odd reflection before the record
        first = held[1]
        yield release(*held, lambda name: 2.0 * first[name][0] - first[name][[2, 1]])


def smoothed_chunks(source, plan):
    """(index, states (n, 2) of x [m] and x' [m/s], F_T [N], F [N], bias sum, x'' [m/s^2])
    of every chunk, last-to-first."""
    reader = ChunkReader(source, plan.chunks, plan.gains.channels)
    pieces = smooth_chunks(plan.gains, reader, record_samples=plan.n_samples)
    if plan.band_gain is not None:
        pieces = restored_chunks(pieces, plan.chunks, plan.band_gain, plan.sample_rate)
    for index, estimate in pieces:
        start, stop = plan.chunks[index]
        states = np.column_stack([estimate["displacement"], estimate["velocity"]])
        force = source.read("force", start, stop)
        ft = transmitted_force(force, estimate["acceleration"], plan.mass)
        if not np.isfinite(ft).all() or not np.isfinite(states).all():
            refuse_non_finite(source, start, stop)
        lo, _ = used_range(plan, index)
        bias = estimate.get("bias")  # summed past the start-up to the end, as States.to_dict
        bias_sum = float(bias[lo:].sum()) if bias is not None else 0.0
        yield index, states, ft, force, bias_sum, estimate["acceleration"]


def _smoother_threshold(plan, vmax: float) -> float:
    """|x'| [m/s] below which used rows are dropped: the in-memory rule on smoothed states
    (the fraction of max |x'|, at least NOISE_MULTIPLE velocity standard deviations)."""
    if plan.sign_fraction is None:
        return 0.0
    return max(plan.sign_fraction * vmax, NOISE_MULTIPLE * plan.gains.std["velocity"])


def _extent(plan, index: int, states, bias_sum: float) -> np.ndarray:
    """Pass 1 of one smoothed chunk: [max |x'|, bias sum, rows]: max |x'| over its used
    range, the bias summed past the start-up to the record's end (the in-memory
    ``estimation.mean_bias``: :meth:`forcestate.estimation.States.to_dict`)."""
    lo, hi = used_range(plan, index)
    vmax = float(np.max(np.abs(states[lo:hi, 1]))) if hi > lo else 0.0
    rows = len(states) - lo if plan.gains.bias_state else 0  # no bias state: mean bias NaN
    return np.array([vmax, bias_sum, rows])


def _smoother_mass_fit(source, plan, cache_bytes: int):
    """A fitted mass on the smoothed chunks (:mod:`forcestate.stream.massfit`): rows
    [x, x', x'', F] kept from pass 1 when the record's fit ``cache_bytes`` (32 bytes a
    sample), else smoothed again for each pass."""
    from forcestate.stream.massfit import band_of, mass_passes

    keep = plan.n_samples * 32 <= cache_bytes
    cache, extents = {}, []

    def rows(states, force, acceleration):
        return np.column_stack([states[:, 0], states[:, 1], acceleration, force])

    for index, states, _, force, bias_sum, acceleration in smoothed_chunks(source, plan):
        extents.append(_extent(plan, index, states, bias_sum))
        if keep:
            cache[index] = rows(states, force, acceleration)

    def pieces():
        if keep:
            yield from ((i, cache[i]) for i in sorted(cache, reverse=True))
        else:
            for index, states, _, force, _, acceleration in smoothed_chunks(source, plan):
                yield index, rows(states, force, acceleration)

    band = band_of(source, plan)
    sums_pass, map_pass = mass_passes(plan, pieces, lambda i: used_range(plan, i), band)
    return run_passes(
        plan,
        extents,
        sums_pass,
        map_pass,
        n_chunks=len(plan.chunks),
        engine="chunked",
        threshold=_smoother_threshold,
    )


def run_smoother_plan(source, plan, *, cache_bytes: int = 0):
    """The smoother passes of a plan (:func:`forcestate.stream.passes.run_passes`).

    Pass 1 smooths the record forward and back and keeps the states when the whole record's
    fit ``cache_bytes``; passes 2 and 3 take the kept states or smooth the record again.

    Returns
    -------
    Identification
    """
    if plan.fit_mass:
        return _smoother_mass_fit(source, plan, cache_bytes)
    keep = plan.n_samples * 24 <= cache_bytes
    cache = {}
    extents = []
    for index, states, ft, _, bias_sum, _ in smoothed_chunks(source, plan):
        extents.append(_extent(plan, index, states, bias_sum))
        if keep:
            cache[index] = (states, ft)

    def chunks():
        """(index, states, F_T, F or None when the states were kept) of every chunk."""
        if keep:
            yield from ((i, *cache[i], None) for i in sorted(cache, reverse=True))
        else:  # smoothed again: the force it read comes along
            yield from ((i, s, ft, f) for i, s, ft, f, _, _ in smoothed_chunks(source, plan))

    def sums_pass(cut):
        for index, states, ft, force in chunks():
            lo, hi = used_range(plan, index)
            if force is None:
                start = plan.chunks[index][0]
                force = source.read("force", start, start + hi)
            offset = plan.chunks[index][0]
            yield chunk_sums(plan, states[:hi], ft[:hi], lo, cut, force[:hi], offset)

    def map_pass(cut, coef, mean, edges):
        for index, states, ft, _ in chunks():
            lo, hi = used_range(plan, index)
            offset = plan.chunks[index][0]
            yield chunk_map(plan, states[:hi], ft[:hi], lo, cut, coef, mean, edges, offset)

    return run_passes(
        plan,
        extents,
        sums_pass,
        map_pass,
        n_chunks=len(plan.chunks),
        engine="chunked",
        threshold=_smoother_threshold,
    )
