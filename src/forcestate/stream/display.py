"""What the figures and the report of a streamed identification are drawn from.

A streamed :class:`~forcestate.identification.Identification` keeps no per-sample arrays,
so :func:`display_sample` reads the record once more, with the engine's own per-chunk
state generators (the observer's :func:`forcestate.stream.chunked.observer_pieces`, the
smoother's :func:`forcestate.stream.smoother.smoothed_chunks`, as
:mod:`forcestate.stream.autoselect` reads them), and keeps

* every k-th sample (k the least prime >= ceil(n / ``max_points``), :func:`sample_step`)
  of time, the measured channels, x, x',
  x'', F_T and the fit's mask (the streamed passes' rule: past the start-up and, for the
  smoother, before the end transient, and |x'| >= the friction threshold computed from
  max |x'| of every settled sample, as :func:`forcestate.stream.passes.run_passes` does);
* the map of every settled sample on the result's grid (what
  :func:`forcestate.plots._data.display_map` bins in memory) and the map of their
  residual F_T - F_T,model, both summed over every sample of the record, so the map
  figures have no holes the decimation would make.

Memory is bounded by the chunk size plus the sample (``max_points`` samples of about
ten arrays, ~15 MB at the default 2e5).  :func:`displayed` turns the result and its sample
into a :class:`DisplayIdentification` the figure code of :mod:`forcestate.plots` reads
unchanged.

``DEFAULT_MAX_POINTS`` = 2e5: the time histories are 9 inches wide (about 1000 pixels at
110 dpi), so 2e5 points are ~200 a pixel column, far more than the eye resolves, while a
drawn line of 2e5 points renders in well under a second; the scatter of the trajectory
stays rasterized.  The sample costs about 70 bytes a point (1.4e7 bytes), small beside
the chunk buffers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from forcestate.errors import InputError
from forcestate.forcemap import ForceStateMap, force_state_map
from forcestate.identification import Identification

__all__ = [
    "DEFAULT_MAX_POINTS",
    "DisplayIdentification",
    "DisplaySample",
    "display_plan",
    "display_sample",
    "displayed",
    "sample_step",
]

DEFAULT_MAX_POINTS = 200_000
MEASURED = ("force", "displacement", "velocity", "acceleration")


@dataclass(frozen=True)
class DisplaySample:
    """Every k-th sample of a streamed record and the full-record display maps.

    Attributes
    ----------
    every : int
        k: the sample holds samples 0, k, 2k, ... of the record.
    n_samples : int
        Samples in the record.
    sample_rate : float
        fs of the record [Hz].
    positions : ndarray of int, shape (m,)
        Sample indices in the record.
    measured : dict of str to ndarray, shape (m,)
        The record's channels at those samples (force [N], displacement [m], velocity
        [m/s], acceleration [m/s^2], those present).
    displacement, velocity, acceleration : ndarray, shape (m,)
        Estimated x [m], x' [m/s], x'' [m/s^2].
    transmitted_force : ndarray, shape (m,)
        F_T = F - M x'' [N] (M the fitted mass when it is fitted).
    settled : ndarray of bool, shape (m,)
        Past the estimator's transients.
    used : ndarray of bool, shape (m,)
        In the fit (the streamed passes' mask).
    threshold : float
        |x'| [m/s] below which settled samples are left out of the fit.
    full_map : ForceStateMap
        F_T of every settled sample of the record on the result's grid.
    residual_map : ForceStateMap
        F_T - F_T,model of every settled sample of the record on the same grid.
    """

    every: int
    n_samples: int
    sample_rate: float
    positions: np.ndarray
    measured: dict[str, np.ndarray]
    displacement: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    transmitted_force: np.ndarray
    settled: np.ndarray
    used: np.ndarray
    threshold: float
    full_map: ForceStateMap
    residual_map: ForceStateMap


@dataclass(frozen=True)
class DisplayIdentification(Identification):
    """A streamed result with the states of its :class:`DisplaySample` (for the figures).

    ``states``, ``recording``, ``transmitted_force`` and ``used`` hold every k-th sample;
    the model, fit statistics, options and warnings are the streamed result's.  The figures
    read ``full_display_map`` and ``full_residual_map`` (binned over every sample) instead
    of re-binning the sample, and ``settled_mask`` as the sample's settled samples.

    Attributes
    ----------
    full_display_map, full_residual_map : ForceStateMap or None
        :attr:`DisplaySample.full_map` and :attr:`DisplaySample.residual_map`.
    settled_mask : ndarray of bool or None
        :attr:`DisplaySample.settled`.
    sample_every : int
        k.
    record_samples : int
        Samples in the whole record.
    """

    full_display_map: ForceStateMap | None = None
    full_residual_map: ForceStateMap | None = None
    settled_mask: np.ndarray | None = None
    sample_every: int = 1
    record_samples: int = 0


def display_plan(source, result, options: dict):
    """The plan of the fit that gave ``result``: :func:`forcestate.stream.plan_identification`
    with the engine's options and the fitted terms (the chosen ones after ``terms="auto"``).

    Parameters
    ----------
    source : ArraySource
        The record.
    result : Identification
        The streamed result.
    options : dict
        The keyword arguments the engine ran with (:func:`forcestate.cli_stream.stream_options`).
    """
    from forcestate.stream.chunked import plan_identification
    from forcestate.terms import shape_names

    kept = {k: v for k, v in options.items() if k not in ("terms", "cache_bytes", "workers")}
    if kept.get("estimator", "observer") == "observer" and "gains" not in kept:
        # the observer's design frequency as the engine found it: no second spectrum
        kept.setdefault("test_frequency", result.options["test_frequency"])
    if kept.get("shape"):  # after terms="auto": the shapes of the chosen terms only
        needed = shape_names(result.model.terms)
        kept["shape"] = {name: value for name, value in kept["shape"].items() if name in needed}
    plan = plan_identification(source, terms=result.model.terms, **kept)
    if plan.settle_samples != result.states.settle_samples:
        raise InputError("the display pass's estimator differs from the identification's")
    return plan


def _state_chunks(source, plan):
    """(first sample, x [m], x' [m/s], x'' [m/s^2], F_T [N], F [N] or None) of every chunk,
    from the engine's generators (the smoother's last-to-first)."""
    if plan.estimator == "smoother":
        from forcestate.stream.smoother import smoothed_chunks

        for index, states, ft, force, _, acceleration in smoothed_chunks(source, plan):
            yield plan.chunks[index][0], states[:, 0], states[:, 1], acceleration, ft, force
    else:
        from forcestate.stream.chunked import observer_pieces

        for first, x, v, acceleration, ft in observer_pieces(source, plan)():
            yield first, x, v, acceleration, ft, None


def _threshold(plan, vmax: float) -> float:
    """The streamed fit's |x'| threshold [m/s] from max |x'| of the settled samples."""
    if plan.estimator == "smoother":
        from forcestate.stream.smoother import _smoother_threshold

        return _smoother_threshold(plan, vmax)
    from forcestate.stream.source import threshold_of

    return threshold_of(plan, vmax)


class _CellSums:
    """count, sum and sum of squares per map cell, added chunk by chunk."""

    def __init__(self, fmap: ForceStateMap):
        self.edges = (fmap.displacement_edges, fmap.velocity_edges)
        self.min_count = fmap.min_count
        self.count = np.zeros(fmap.count.shape, dtype=np.int64)
        self.total = np.zeros(fmap.count.shape)
        self.squares = np.zeros(fmap.count.shape)

    def add(self, x, v, values, mask) -> None:
        part = force_state_map(x, v, values, edges=self.edges, min_count=1, mask=mask)
        self.count += part.count
        self.total += part.total
        self.squares += part.total_squares

    def map(self) -> ForceStateMap:
        return ForceStateMap(*self.edges, self.count, self.total, self.squares, self.min_count)


def sample_step(n_samples: int, max_points: int) -> int:
    """k of the display sample: the least prime >= ceil(n / max_points) (1 when every
    sample fits; :func:`forcestate.plots._data.prime_step`).

    A record's excitation often has a whole number of samples a period (a 10 Hz sine
    at 1 kHz: 100); a k that shares a factor with it keeps only some phases (every 50th
    sample of that sine falls on two phases near the zero crossings, and the time
    histories and the trajectory show noise).  A prime k visits every phase of any
    period it does not divide.
    """
    from forcestate.plots._data import prime_step

    return prime_step(math.ceil(n_samples / max_points))


def display_sample(source, plan, result, max_points: int = DEFAULT_MAX_POINTS) -> DisplaySample:
    """One pass over the record: every k-th sample and the full-record display maps.

    Parameters
    ----------
    source : ArraySource
        The record, open.
    plan : StreamPlan
        The plan of the fit (:func:`display_plan`).
    result : Identification
        The streamed result (its model, fitted mass and map grid).
    max_points : int
        At most this many samples are kept: k >= ceil(n / max_points) (:func:`sample_step`).

    Returns
    -------
    DisplaySample
    """
    max_points = int(max_points)
    if max_points < 16:
        raise InputError(f"max_points must be at least 16, got {max_points}")
    n = plan.n_samples
    every = sample_step(n, max_points)
    settle = plan.settle_samples
    tail = settle if plan.estimator == "smoother" else 0
    mass = float(result.model.mass.value)
    shown, residual = _CellSums(result.force_map), _CellSums(result.force_map)
    roles = [role for role in MEASURED if role in source.arrays]
    pieces, vmax = {}, 0.0
    for first, x, v, acceleration, ft, force in _state_chunks(source, plan):
        stop = first + x.size
        if force is None:
            force = source.read("force", first, stop)
        if plan.fit_mass:  # the engine's F_T is F then: the fitted M is known now
            ft = force - mass * acceleration
        position = np.arange(first, stop)
        settled = (position >= settle) & (position < n - tail)
        if settled.any():
            vmax = max(vmax, float(np.max(np.abs(v[settled]))))
            model = result.model.transmitted_force(x, v, plan.sample_rate)
            shown.add(x, v, ft, settled)
            residual.add(x, v, ft - model, settled)
        pick = np.arange((-first) % every, x.size, every)  # copies: no view keeps a chunk
        channels = {"force": force[pick]}
        for role in roles[1:]:
            channels[role] = source.read(role, first, stop)[pick]
        pieces[first] = (position[pick], x[pick], v[pick], acceleration[pick], ft[pick],
                         settled[pick], channels)  # fmt: skip
    ordered = [pieces[first] for first in sorted(pieces)]
    position, x, v, acceleration, ft, settled = (
        np.concatenate([piece[k] for piece in ordered]) for k in range(6)
    )
    measured = {role: np.concatenate([piece[6][role] for piece in ordered]) for role in roles}
    threshold = _threshold(plan, vmax)
    used = settled & ~((v < threshold) & (v > -threshold))  # the kernels' |x'| >= threshold
    return DisplaySample(
        every=every,
        n_samples=n,
        sample_rate=float(plan.sample_rate),
        positions=position,
        measured=measured,
        displacement=x,
        velocity=v,
        acceleration=acceleration,
        transmitted_force=ft,
        settled=settled,
        used=used,
        threshold=float(threshold),
        full_map=shown.map(),
        residual_map=residual.map(),
    )


def displayed(result, sample: DisplaySample, *, start_time: float = 0.0):
    """The streamed ``result`` with the states of ``sample``, for the figures.

    Parameters
    ----------
    result : Identification
        The streamed result.
    sample : DisplaySample
        Its display sample (:func:`display_sample`).
    start_time : float
        Time of the record's first sample [s].

    Returns
    -------
    DisplayIdentification
        ``recording`` at fs / k from ``start_time``; ``states`` the sample's estimates with
        the start-up in sample units (the settled samples are ``settled_mask``).
    """
    from dataclasses import fields

    from forcestate.estimation import States
    from forcestate.recording import Channel, Recording, Role

    summary = result.states
    rate = sample.sample_rate / sample.every
    first_settled = np.flatnonzero(sample.settled)
    settle = int(first_settled[0]) if first_settled.size else sample.settled.size
    states = States(
        sample.displacement,
        sample.velocity,
        sample.acceleration,
        rate,
        summary.estimator,
        tuple(summary.channels),
        displacement_std=summary.displacement_std,
        velocity_std=summary.velocity_std,
        acceleration_std=summary.acceleration_std,
        settle_samples=settle,
        warnings=tuple(summary.warnings),
        noise_levels=tuple(summary.noise_levels),
        noise_methods=tuple(summary.noise_methods),
        jerk_intensity=summary.jerk_intensity,
        design=summary.design,
        gain_restored=summary.gain_restored,
    )
    # the constructor, not from_arrays: a sample of a validated record is not re-judged
    # (every k-th sample of a rarely-changing channel may be constant)
    recording = Recording(
        sample_rate=rate,
        channels={
            Role(name): Channel(name=name, role=Role(name), data=np.asarray(data, dtype=float))
            for name, data in sample.measured.items()
        },
        start_time=float(start_time),
        source=result.recording.source,
        warnings=tuple(result.recording.warnings),
    )
    own = {f.name: getattr(result, f.name) for f in fields(Identification)}
    own.update(
        states=states,
        recording=recording,
        transmitted_force=sample.transmitted_force,
        used=sample.used,
    )
    return DisplayIdentification(
        **own,
        full_display_map=sample.full_map,
        full_residual_map=sample.residual_map,
        settled_mask=sample.settled,
        sample_every=sample.every,
        record_samples=sample.n_samples,
    )
