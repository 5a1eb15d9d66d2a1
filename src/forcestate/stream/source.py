"""Chunk sources and per-chunk pieces of the streaming identification.

:class:`ArraySource` reads a record (arrays, HDF5 or Zarr, opened and checked by
:mod:`forcestate.stream.mapped`) chunk by chunk; the observer's transfer-function form
with its carried state; the transmitted force of a chunk; the sufficient statistics
:class:`FitSums` of the linear fit and the per-chunk reductions that fill them (see
:mod:`forcestate.stream`); the velocity reversals in them are
:class:`forcestate.stream.signs.SignRun`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forcestate.errors import InputError
from forcestate.estimation.observer import ObserverGains
from forcestate.estimation.observer_noise import NO_MOMENTS, StateMoments
from forcestate.estimation.states import (  # noqa: F401  (the stream's spectrum limits)
    EXACT_SPECTRUM_LIMIT,
    SPECTRUM_SEGMENT,
    segment_power_frequency,
)
from forcestate.recording import check_sample_rate
from forcestate.stream.kernels import (
    TERM_CODES,
    _guess_tolerance,
    _map_and_residual,
    _normal_equations,
    _transmitted,
)
from forcestate.stream.layout import refuse_non_finite
from forcestate.stream.observer_kernels import _filter_block, _filter_block_233, _free_response
from forcestate.stream.signs import NO_SIGNS, SignRun, sign_run


# ----------------------------------------------------------------------------- sources
class ArraySource:
    """A record held in memory (SI arrays), read chunk by chunk.

    Parameters
    ----------
    sample_rate : float
        fs [Hz].
    force, acceleration, displacement : ndarray, shape (n_samples,)
        [N], [m/s^2], [m].
    velocity : ndarray, shape (n_samples,), optional
        [m/s].
    """

    description = None  # the RecordSummary of a record read whole (describe() otherwise)
    start_time = 0.0  # time of the first sample [s] (the figures' time axis)

    def __init__(self, sample_rate, force, acceleration, displacement, velocity=None, name=""):
        self.sample_rate = check_sample_rate(sample_rate, source=name or None)
        self.arrays = {"force": force, "acceleration": acceleration, "displacement": displacement}
        if velocity is not None:
            self.arrays["velocity"] = velocity
        self.name = name or "<memory>"
        sizes = {key: np.shape(value) for key, value in self.arrays.items()}
        if len({s for s in sizes.values()}) != 1 or len(sizes["force"]) != 1:
            raise InputError(f"channels must be 1-D and equally long, got {sizes}", source=name)
        self.n_samples = int(sizes["force"][0])

    @classmethod
    def of_recording(cls, recording, name: str | None = None) -> ArraySource:
        """The channels of a :class:`~forcestate.recording.Recording` read whole, with its
        description (channels, units, the reader's warnings) for the result."""
        from forcestate.identification import RecordSummary

        arrays = (recording.force, recording.acceleration, recording.displacement)
        source = cls(recording.sample_rate, *arrays, recording.velocity, name or recording.source)
        source.description = RecordSummary.of(recording)
        source.start_time = float(recording.start_time)
        return source

    def describe(self):
        """The record's :class:`~forcestate.identification.RecordSummary`."""
        from forcestate.identification import RecordSummary

        if self.description is not None:
            return self.description
        roles = ("force", "acceleration", "displacement", "velocity")
        present = [role for role in roles if role in self.arrays]
        return RecordSummary.of_layout(self.name, self.sample_rate, self.n_samples, present)

    @property
    def has_velocity(self) -> bool:
        return "velocity" in self.arrays

    def read(self, role: str, start: int, stop: int) -> np.ndarray:
        return np.asarray(self.arrays[role][start:stop], dtype=float)

    def close(self) -> None:
        """Nothing to release for in-memory arrays."""


# ----------------------------------------------------------------------------- pieces
def chunk_inputs(source: ArraySource, start: int, stop: int, channels: tuple) -> tuple:
    """Filter inputs of samples start:stop with two neighbours either side.

    Returns
    -------
    u_ext : ndarray, shape (n_channels, stop - start + 4)
        Placeholders (never used) beyond the ends of the record.
    at_start, at_end : bool
        Whether the chunk begins / ends the record.
    """
    lo, hi = max(start - 2, 0), min(stop + 2, source.n_samples)
    rows = np.zeros((len(channels), stop - start + 4))
    offset = 2 - (start - lo)
    for i, role in enumerate(channels):
        values = source.read(role, lo, hi)
        rows[i, offset : offset + values.size] = values
    return rows, start == 0, stop == source.n_samples


@dataclass(frozen=True)
class FilterForm:
    """The observer as the transfer functions :func:`run_lti` applies.

    Attributes
    ----------
    num : ndarray, shape (n_inputs, n_outputs, n_states + 1)
        Numerators of each input/output pair.
    den : ndarray, shape (n_states + 1,)
        Common denominator (den[0] = 1).
    ad, cd : ndarray
        Discrete state and output matrices (free response of the initial state).

    The carried state is a flat vector: the lfilter delays of every pair
    (n_inputs * n_outputs * n_states), the free-response state (n_states), its
    initial size and a flag that it is still being added.  Only each output's delays
    summed over the inputs matter; the two-input kernel keeps that sum in the first
    input's slots.
    """

    num: np.ndarray
    den: np.ndarray
    ad: np.ndarray
    cd: np.ndarray

    def __post_init__(self):
        for name in ("num", "den", "ad", "cd"):
            object.__setattr__(self, name, np.ascontiguousarray(getattr(self, name), float))

    @property
    def n_delays(self) -> int:
        return self.num.shape[0] * self.num.shape[1] * (self.num.shape[2] - 1)


def filter_form(gains: ObserverGains) -> FilterForm:
    """Transfer-function form of designed gains (as :func:`run_lti` builds it)."""
    from scipy import signal

    nums = []
    den = None
    for j in range(gains.bd.shape[1]):
        num, den = signal.ss2tf(gains.ad, gains.bd[:, [j]], gains.cd, gains.dd[:, [j]])
        nums.append(num)
    den = np.asarray(den, dtype=float)
    return FilterForm(np.array(nums) / den[0], den / den[0], gains.ad, gains.cd)


def filter_chunk(
    form: FilterForm, u_ext, at_start, at_end, state, out=None, where=None
) -> np.ndarray:
    """Observer outputs of one chunk, shape (n, n_outputs); ``state`` is advanced in place.

    ``out`` (C-contiguous, shape (n, n_outputs)) receives them when given; ``where``
    (source, start, stop) names the chunk when its outputs are not finite
    (:func:`refuse_non_finite`).
    """
    if out is None:
        out = np.empty((u_ext.shape[1] - 4, form.cd.shape[0]))
    if form.num.shape == (2, 3, 4):
        _filter_block_233(u_ext, at_start, at_end, form.num, form.den, state, out)
        _free_response(form.ad, form.cd, state, form.n_delays, out)
    else:
        _filter_block(u_ext, at_start, at_end, form.num, form.den, form.ad, form.cd, state, out)
    if not (np.isfinite(out[-1]).all() and np.isfinite(state).all()):
        if where is not None:
            refuse_non_finite(*where)
        raise InputError("the motion channels contain non-finite values (NaN or inf)")
    return out


def initial_state(form: FilterForm, source, sample_rate: float, channels: tuple, dd):
    """The carried filter state at the first sample (as :func:`run_observer` starts).

    With a first-order hold the internal state is x - Dd u_0 of the corrected first input.
    """
    head = source.read("displacement", 0, 2)
    n = form.ad.shape[0]
    x0 = np.zeros(n)
    x0[0] = head[0]
    if source.has_velocity:
        x0[1] = source.read("velocity", 0, 1)[0]
    else:
        x0[1] = (head[1] - head[0]) * sample_rate
    first = np.array([source.read(role, 0, 3) for role in channels])
    x0 = x0 - dd @ (first[:, 0] - ((first[:, 2] - 2.0 * first[:, 1]) + first[:, 0]) / 12.0)
    scale = np.max(np.abs(x0)) or 1.0
    return np.concatenate([np.zeros(form.n_delays), x0, [scale, 1.0]])


def transmitted_chunk(
    source, design, start, stop, states, mass, acceleration=None, force=None
) -> np.ndarray:
    """F_T = F - M (a_m + bias) of a chunk [N] (``acceleration``, ``force``: if already read)."""
    if force is None:
        force = source.read("force", start, stop)
    if acceleration is None:
        acceleration = source.read("acceleration", start, stop)
    ft = np.empty(force.size)
    if not _transmitted(force, acceleration, states, float(mass), bool(design.augmented), ft):
        refuse_non_finite(source, start, stop)
    return ft


def stream_frequency(source: ArraySource, chunk_size: int, fraction: float = 0.99) -> float:
    """Highest test frequency [Hz] of the force: the in-memory definition
    (:func:`forcestate.estimation.states.segment_power_frequency`) read from the source."""
    return segment_power_frequency(
        lambda start, stop: source.read("force", start, stop),
        source.n_samples,
        source.sample_rate,
        fraction,
    )


@dataclass(frozen=True)
class FitSums:
    """Sufficient statistics of the linear fit: add them across chunks or records.

    Attributes
    ----------
    names : tuple of str
        Term names, in column order.
    gram : ndarray, shape (n_terms, n_terms)
        A^T A of the raw (unscaled) used rows.
    cross : ndarray, shape (n_terms,)
        A^T y [N x column unit].
    n_used : int
        Rows accumulated.
    target_sum : float
        Sum of the target F_T [N].
    extremes : ndarray, shape (4,)
        min x, max x [m], min x', max x' [m/s] over the used rows.
    inertia : ndarray, shape (n_terms + 4,)
        A^T (F - F_T), sum (F - F_T)^2, sum F^2, sum x^2 and sum x'^2 over the used rows,
        F - F_T = M x'' being the inertial force [N] (the error analysis).
    signs : SignRun
        The velocity reversals of the used rows (the friction diagnostic).
    moments : StateMoments
        Of the observer's x, x' and F over every row past the start-up transient (the
        damping-bias warning, :func:`forcestate.estimation.observer_noise.moment_warnings`;
        empty for the smoother).
    """

    names: tuple[str, ...]
    gram: np.ndarray
    cross: np.ndarray
    n_used: int
    target_sum: float
    extremes: np.ndarray
    inertia: np.ndarray
    signs: SignRun = NO_SIGNS
    moments: StateMoments = NO_MOMENTS

    @property
    def velocity_reversals(self) -> int:
        """Sign changes of the non-zero used velocities (as
        :func:`forcestate.fit.diagnostics.velocity_reversals` on the whole record)."""
        return self.signs.reversals

    def merged(self, other: FitSums) -> FitSums:
        """Statistics of both row sets."""
        if self.names != other.names:
            raise InputError("fit statistics of different term lists cannot be merged")
        lo = np.minimum(self.extremes, other.extremes)
        hi = np.maximum(self.extremes, other.extremes)
        return FitSums(
            self.names,
            self.gram + other.gram,
            self.cross + other.cross,
            self.n_used + other.n_used,
            self.target_sum + other.target_sum,
            np.array([lo[0], hi[1], lo[2], hi[3]]),
            self.inertia + other.inertia,
            self.signs.merged(other.signs),
            self.moments.merged(other.moments),
        )

    def scale(self) -> np.ndarray:
        """RMS of each column, shape (n_terms,)."""
        return np.sqrt(np.diag(self.gram) / max(self.n_used, 1))

    def solve(self, correction=None) -> tuple:
        """Column-scaled normal-equation solution.

        Parameters
        ----------
        correction : ndarray, shape (n_terms,), optional
            A^T r of a previous solution's residual; the result then refines it.

        Returns
        -------
        coefficients : ndarray, shape (n_terms,)
        singular : ndarray, shape (n_terms,)
            Singular values of the scaled design.
        """
        n_terms = len(self.names)
        if self.n_used <= n_terms:
            raise InputError(f"only {self.n_used} usable rows for {n_terms} terms")
        scale = self.scale()
        zero = [self.names[i] for i in np.flatnonzero(scale == 0)]
        if zero:
            raise InputError(
                f"term(s) {', '.join(zero)} are zero on every used sample; "
                "the data cannot identify them"
            )
        scaled = self.gram / np.outer(scale, scale)
        rhs = (self.cross if correction is None else correction) / scale
        eigen = np.clip(np.linalg.eigvalsh(scaled)[::-1], 0.0, None)
        solution = np.linalg.lstsq(scaled, rhs, rcond=None)[0]
        return solution / scale, np.sqrt(eigen)

    def mass_sensitivity(self, mass: float) -> np.ndarray:
        """d(coefficients)/dM for a fixed mass [SI per kg], shape (n_terms,).

        F_T = F - M x'', so dM moves the target by -x'' dM and the coefficients by
        -(A^T A)^-1 A^T x'' dM (as :func:`fit.uncertainty.mass_sensitivity`).
        """
        return self.solve(correction=-self.inertia[: len(self.names)] / float(mass))[0]

    def inertial_force_ratio(self) -> float:
        """RMS(M x'') / RMS(F) over the used rows."""
        p = len(self.names)
        inertial, applied = self.inertia[p], self.inertia[p + 1]
        return float(np.sqrt(inertial / applied)) if applied > 0 else float("nan")

    def motion_frequency(self) -> float:
        """sqrt(mean x'^2 / mean x^2) / (2 pi) over the used rows [Hz]: the error analysis's
        test frequency of every engine (:func:`forcestate.fit.diagnostics.motion_frequency`)."""
        from forcestate.fit.diagnostics import rms_frequency

        p = len(self.names)
        return rms_frequency(self.inertia[p + 3], self.inertia[p + 2])


def combine_extents(extents) -> tuple:
    """(max |x'|, mean bias) from per-chunk :func:`velocity_extent` results."""
    total = np.array([0.0, 0.0, 0.0])
    for extent in extents:
        total = np.array([max(total[0], extent[0]), total[1] + extent[1], total[2] + extent[2]])
    return total[0], (total[1] / total[2] if total[2] else float("nan"))


def threshold_of(plan, vmax: float) -> float:
    """|x'| below which used rows are dropped (0 without sign terms)."""
    return 0.0 if plan.sign_fraction is None else plan.sign_fraction * vmax


def initial_fit(sums: FitSums) -> tuple:
    """(coefficients, mean target) of the first normal-equation solve."""
    return sums.solve()[0], sums.target_sum / sums.n_used


def empty_sums(names: tuple) -> FitSums:
    p = len(names)
    extremes = np.array([np.inf, -np.inf, np.inf, -np.inf])
    return FitSums(names, np.zeros((p, p)), np.zeros(p), 0, 0.0, extremes, np.zeros(p + 4))


def sums_of_chunk(states, ft, first, threshold, names, shape, force, offset=0) -> FitSums:
    """FitSums of one chunk's used rows (rows from ``first`` with |x'| >= threshold).

    ``force`` is the chunk's applied force F [N], for the inertia sums; ``offset`` the
    record index [samples] of the chunk's first row (the reversal count's order).
    """
    codes = _codes(names)
    p = codes.size
    gram, cross, inertia = np.zeros((p, p)), np.zeros(p), np.zeros(p + 4)
    sums = np.array([0.0, 0.0, np.inf, -np.inf, np.inf, -np.inf])
    x_db, v_s = float(shape.get("x_db", 0.0)), float(shape.get("v_s", 1.0))
    force = np.asarray(force, dtype=float)
    _normal_equations(
        states, ft, force, first, threshold, codes, x_db, v_s, gram, cross, sums, inertia
    )
    gram = np.tril(gram) + np.tril(gram, -1).T
    velocity = states[first:, 1]
    signs = sign_run(velocity, np.abs(velocity) >= threshold, offset + first)
    return FitSums(
        tuple(names), gram, cross, int(sums[0]), float(sums[1]), sums[2:].copy(), inertia, signs
    )


def map_of_chunk(
    states, ft, first, threshold, names, shape, coef, mean, edges, column_sums=True, offset=0
) -> tuple:
    """(cells, resid) arrays of :func:`_map_and_residual` for one chunk.

    ``edges`` is (x edges, x' edges[, batch bounds]) (:func:`result.edges_of`); with the
    batch bounds (samples, :func:`fit.uncertainty.batch_bounds`) the chunk, whose first
    row is sample ``offset`` of the record, is cut at them and resid has one row per
    batch, with the batch's A^T A after the residual sums (zero rows for batches not in
    this chunk).  ``column_sums=False`` leaves out the per-cell design column sums
    (only a fit on the map needs them): cells then has 3 columns.
    """
    codes = _codes(names)
    p = codes.size
    n_cells = (edges[0].size - 1) * (edges[1].size - 1)
    cells = np.zeros((n_cells, 3 + p * bool(column_sums)))
    x_db, v_s = float(shape.get("x_db", 0.0)), float(shape.get("v_s", 1.0))
    tolerance = max(_guess_tolerance(edges[0]), _guess_tolerance(edges[1]))
    bounds = edges[2] if len(edges) > 2 else np.array([0, offset + ft.size])
    resid = np.zeros((bounds.size - 1, 3 + p + p * p * (len(edges) > 2)))
    for batch in range(bounds.size - 1):  # the part of the chunk in each batch
        lo = min(max(int(bounds[batch]) - offset, 0), ft.size)
        hi = min(max(int(bounds[batch + 1]) - offset, 0), ft.size)
        if hi <= max(lo, first):
            continue
        _map_and_residual(
            states[lo:hi],
            ft[lo:hi],
            max(first - lo, 0),
            threshold,
            codes,
            x_db,
            v_s,
            coef,
            mean,
            edges[0],
            edges[1],
            tolerance,
            cells,
            resid[batch],
        )
    return cells, resid


def _codes(names) -> np.ndarray:
    unsupported = [name for name in names if name not in TERM_CODES]
    if unsupported:
        raise InputError(
            f"term(s) {', '.join(unsupported)} are not supported by the streaming path; "
            "use the in-memory identify"
        )
    return np.array([TERM_CODES[name] for name in names], dtype=np.int64)
