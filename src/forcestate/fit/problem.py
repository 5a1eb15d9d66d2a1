"""The rows of an identification's fit: design and target rows, the band filter of a fitted
mass, the breakaway rows of the term selection, the Jacobian and the covariance of the fitted
quantities (:func:`forcestate.pipeline.identify` and :mod:`forcestate.multirecord`)."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from forcestate.estimation.result import States
from forcestate.fit.linear import (
    AUTO_GUARD_SAMPLES,
    DEFAULT_GUARD_SAMPLES,
    map_design,
    sample_mask,
)
from forcestate.fit.separable import ShapeRange, default_shape_range
from forcestate.fit.uncertainty import Uncertainty, batch_means_uncertainty, hac_uncertainty
from forcestate.forcemap import ForceStateMap, force_state_map, transmitted_force
from forcestate.model import Parameter
from forcestate.recording import Recording
from forcestate.terms import (
    SHAPE_PARAMETERS,
    Group,
    StateData,
    design_matrix,
    get_term,
    shape_names,
    unit_of,
)

if TYPE_CHECKING:
    from forcestate.fit.gram import ChunkedFit

__all__ = [
    "FitData",
    "band_filter",
    "band_sos",
    "chunkable",
    "fit_chunked",
    "fit_coverage",
    "fit_data",
    "fit_rows",
    "fitted_parameter",
    "jacobian",
    "masked_band",
    "parameter_errors",
    "shape_ranges",
    "stick_builder",
    "used_samples",
]


@dataclass(frozen=True)
class FitData:
    """The states and rows one identification fits (made by :func:`fit_data`).

    Attributes
    ----------
    states : States
        The estimated (and gain-restored) states.
    force : ndarray, shape (n_samples,)
        Applied force F [N] (low-passed as spectral states are).
    target : ndarray, shape (n_samples,)
        F - M x'' [N] with the given mass (F with a fitted one).
    fit_target : ndarray, shape (n_samples,)
        The target the fit sees [N] (band-filtered with a fitted mass).
    band : callable or None
        The low-pass of target and columns with a fitted mass (:func:`band_filter`).
    used : ndarray of bool, shape (n_samples,)
        Samples that enter the fit.
    fmap : ForceStateMap
        The map of ``target`` on the used samples.
    fit_on : str
        ``"samples"`` or ``"map"``.
    """

    states: States
    force: np.ndarray
    target: np.ndarray
    fit_target: np.ndarray
    band: Callable[[np.ndarray], np.ndarray] | None
    used: np.ndarray
    fmap: ForceStateMap
    fit_on: str

    @property
    def on(self) -> str:
        return "map" if self.fit_on == "map" else "samples"

    def columns(
        self, names: Sequence[str], shape: Mapping[str, float], fit_mass: bool
    ) -> np.ndarray:
        """Design columns on every sample (with x'' last when the mass is fitted)."""
        states = self.states
        state = StateData(states.displacement, states.velocity, states.sample_rate)
        if fit_mass:  # filled column by column: no full-size temporary design
            columns = np.empty((states.acceleration.size, len(names) + 1))
            for j, name in enumerate(names):
                columns[:, j] = design_matrix((name,), state, shape)[:, 0]
            columns[:, -1] = states.acceleration
        else:
            columns = design_matrix(names, state, shape)
        return columns if self.band is None else self.band(columns)

    def rows(self, columns: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        """(design rows, target rows, rows left out) of the fit from ``columns``."""
        return fit_rows(columns, self.fit_target, self.used, self.fit_on, self.fmap, self.states)


def used_samples(
    states: States, names: Sequence[str], *, sign_velocity_fraction: float, auto: bool
) -> np.ndarray:
    """The samples an identification fits, shape (n_samples,), bool: :func:`sample_mask` on
    the states' transients (:meth:`States.valid_mask`) and velocity noise, with the wider
    guard of the term selection when ``auto``."""
    return sample_mask(
        states.velocity,
        names,
        settle_samples=states.settle_samples,
        tail_samples=states.tail_samples,
        sign_velocity_fraction=sign_velocity_fraction,
        velocity_std=states.velocity_std,
        guard_samples=AUTO_GUARD_SAMPLES if auto else DEFAULT_GUARD_SAMPLES,
    )


def fit_rows(
    columns: np.ndarray,
    target: np.ndarray,
    used: np.ndarray,
    fit_on: str,
    fmap: ForceStateMap,
    states,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Design and target rows of the fit (samples, or map cell means), and the rows left out.

    Parameters
    ----------
    columns : ndarray, shape (n_samples, n_columns)
        Design columns on every sample.
    target : ndarray, shape (n_samples,)
        Fitted force [N] on every sample.
    used : ndarray of bool, shape (n_samples,)
        Samples that enter the fit.
    fit_on : str
        ``"samples"`` or ``"map"``.
    fmap : ForceStateMap
        The map whose cells give the rows of a fit on the map.
    states : States
        The estimated states (displacement [m], velocity [m/s]).
    """
    if fit_on == "samples":
        return columns[used], target[used], int((~used).sum())
    return map_design(
        fmap, states.displacement[used], states.velocity[used], columns[used], target[used]
    )


def band_cutoff(recording) -> float | None:
    """Cut-off [Hz] of the band filter of a fitted mass (:func:`band_filter`): 10 x the
    frequency below which 99 % of the force power lies; None when that is at or above
    0.4 fs (no filter)."""
    from forcestate.estimation.states import highest_test_frequency

    cutoff = 10.0 * highest_test_frequency(recording.force, recording.sample_rate)
    return None if cutoff >= 0.4 * recording.sample_rate else float(cutoff)


def band_sos(recording, cutoff: float | None = None) -> np.ndarray | None:
    """Second-order sections of the band filter of a fitted mass: a 4th-order Butterworth
    low-pass at :func:`band_cutoff` (or at ``cutoff`` [Hz], that one already found), shape
    (2, 6); None when there is no filter."""
    from forcestate.zero_phase import butter_lowpass_sos

    cutoff = band_cutoff(recording) if cutoff is None else cutoff
    if cutoff is None:
        return None
    return butter_lowpass_sos(4, cutoff, recording.sample_rate)


def masked_band(sos: np.ndarray, values: np.ndarray, used: np.ndarray) -> np.ndarray:
    """The zero-phase low-pass of ``values`` with every row outside ``used`` set to zero first.

    Parameters
    ----------
    sos : ndarray, shape (n_sections, 6)
        The filter (:func:`band_sos`).
    values : ndarray, shape (n_samples,) or (n_samples, n_columns)
        Target or design columns [any unit].
    used : ndarray of bool, shape (n_samples,)
        The rows where the fitted equation holds.

    Returns
    -------
    ndarray, the shape of ``values``
        A new array, ``sosfiltfilt(sos, values * used)`` (:mod:`forcestate.zero_phase`): a
        linear map that reads only the used rows, so wherever target = columns @ c holds on
        them, the filtered target equals the filtered columns @ c on every row.
    """
    from forcestate.zero_phase import sosfiltfilt

    values = np.asarray(values, dtype=float)
    used = np.asarray(used, dtype=bool)
    return sosfiltfilt(sos, np.where(used if values.ndim == 1 else used[:, None], values, 0.0))


def band_filter(recording, states, used: np.ndarray) -> Callable[[np.ndarray], np.ndarray] | None:
    """Zero-phase low-pass above the test band, applied to target and columns alike.

    With the mass fitted, white accelerometer noise in the x'' column biases M
    toward zero (errors in variables), most where x'' is nearly collinear with x.
    Filtering F and every design column by the same linear filter keeps the
    equation exact and removes the noise outside the band: a 4th-order
    Butterworth at 10 x the frequency below which 99 % of the force power lies
    (at most 0.4 fs), run forward and backward as ``scipy.signal.sosfiltfilt``
    (:mod:`forcestate.zero_phase`, equal to it and without scipy.signal's import cost)
    over samples ``settle:n``.  None when that cut-off is above 0.4 fs.

    Exact only where the equation holds: the rows left out of the fit (``used`` False:
    friction samples near zero velocity, where the model's F_F sign(x') is not the sticking
    force, and the estimators' transients) are set to zero in target and columns before the
    filter (:func:`masked_band`), so they do not spread into the fitted rows.  (Filtered
    over every sample, the sticking force's mismatch of up to 2 F_F leaked into the rows
    within the impulse response's reach of every reversal, where x'' is largest: on a
    noise-free Coulomb joint tested at 3 Hz the fitted mass came out 4.9 kg for 0.9 kg.)
    """
    sos = band_sos(recording)
    if sos is None:
        return None
    start = states.settle_samples
    used = np.asarray(used, dtype=bool)

    def apply(values):
        if start == 0:  # a fresh array
            return masked_band(sos, values, used)
        out = np.array(values, dtype=float, copy=True)
        out[start:] = masked_band(sos, out[start:], used[start:])
        return out

    return apply


def stick_builder(
    states, stick: np.ndarray, direction: np.ndarray, fixed_shape: Mapping[str, float]
) -> Callable[[Sequence[str], Mapping[str, float]], np.ndarray]:
    """``build(names, shape)``: design rows at the breakaway samples with x' -> 0.

    The velocity of each breakaway sample is replaced by a vanishing value of the
    slip's sign, so the model there gives its static friction level.  Memory terms
    (whose state is integrated over the record) are evaluated on the whole record.
    """
    at_rest = states.velocity.copy()
    at_rest[stick] = direction * 1e-300
    whole = StateData(states.displacement, at_rest, states.sample_rate)
    rows = StateData(states.displacement[stick], at_rest[stick], states.sample_rate)

    def build(names, shape):
        shape = {**shape, **fixed_shape}
        out = np.empty((stick.size, len(names)))
        for j, name in enumerate(names):
            if get_term(name).group == Group.MEMORY:
                out[:, j] = design_matrix((name,), whole, shape)[stick, 0]
            else:
                out[:, j] = design_matrix((name,), rows, shape)[:, 0]
        return out

    return build


def jacobian(
    build_rows: Callable[[Mapping[str, float]], np.ndarray],
    shape: Mapping[str, float],
    free: Sequence[str],
    coefficients: np.ndarray,
    design: np.ndarray,
) -> np.ndarray:
    """d(model)/d(coefficients, free shapes) on the fit rows, shape (n_rows, n_coef + n_free).

    The shape columns are central differences of ``build_rows(shape) @ coefficients`` with a
    relative step of 1e-4; the lower point is kept at or above 0 only for a shape whose
    domain (:data:`forcestate.terms.SHAPE_PARAMETERS`) is not ``"real"`` (a negative
    ``beta_delta`` is differenced about itself, not between 0 and its value).
    """
    columns = [design]
    for name in free:
        value = shape[name]
        step = 1e-4 * max(abs(value), 1e-12)
        low = value - step
        if SHAPE_PARAMETERS[name].domain != "real":
            low = max(low, 0.0)
        up = build_rows({**shape, name: value + step}) @ coefficients
        down = build_rows({**shape, name: low}) @ coefficients
        columns.append(((up - down) / (value + step - low))[:, None])
    return np.hstack(columns)


def parameter_errors(
    jacobian: np.ndarray,
    residual: np.ndarray,
    values: np.ndarray,
    names: Sequence[str],
    used: np.ndarray,
    *,
    on: str,
    covariance: str,
) -> Uncertainty:
    """Batch-means (default) or HAC covariance of the fitted quantities.

    Fits on samples place each residual at its sample index among all the record's samples
    (``used`` is the mask of the fitted ones); fits on the map use the plain sandwich.
    """
    if on == "samples":
        index, total, bandwidth = np.flatnonzero(used), used.size, None
    else:
        index, total, bandwidth = np.arange(residual.size), residual.size, 0
    if on == "samples" and covariance == "batch-means":
        return batch_means_uncertainty(
            jacobian, residual, values, names, sample_index=index, n_total=total
        )
    return hac_uncertainty(
        jacobian,
        residual,
        values,
        names,
        sample_index=index,
        n_total=total,
        bandwidth=bandwidth,
    )


def fitted_parameter(
    name: str, value: float, errors: Uncertainty | None, fixed: bool = False
) -> Parameter:
    """A fitted or fixed quantity with its unit, and its stderr and 95 % interval if known."""
    if errors is not None and name in errors.names:
        se, ci = errors.of(name)
        return Parameter(name, float(value), unit_of(name), se, ci, fixed)
    return Parameter(name, float(value), unit_of(name), fixed=fixed)


def fit_data(
    recording: Recording,
    states: States,
    force: np.ndarray,
    names: Sequence[str],
    *,
    auto: bool,
    fixed_mass: float,
    fit_mass: bool,
    fit_on: str,
    sign_velocity_fraction: float,
    map_bins,
    map_min_count: int,
) -> FitData:
    """The target F - M x'' [N], the used samples and the map of the target on them.

    Parameters
    ----------
    recording : Recording
        The record (its force sets the band filter of a fitted mass).
    states : States
        The estimated states.
    force : ndarray, shape (n_samples,)
        Applied force F [N] (low-passed as spectral states are).
    names : sequence of str
        The terms (or the candidates of the selection, ``auto``).
    auto : bool
        Terms chosen by the selection (wider guard of friction samples).
    fixed_mass : float
        Given mass M [kg] (0 when fitted).
    fit_mass : bool
        M fitted: target and columns are band-filtered alike, on the used samples only
        (:func:`band_filter`).
    fit_on : str
        ``"samples"`` or ``"map"``.
    sign_velocity_fraction, map_bins, map_min_count
        As :func:`forcestate.pipeline.identify`.
    """
    target = transmitted_force(force, states.acceleration, fixed_mass)
    used = used_samples(states, names, sign_velocity_fraction=sign_velocity_fraction, auto=auto)
    band = band_filter(recording, states, used) if fit_mass else None
    fmap = force_state_map(
        states.displacement,
        states.velocity,
        target,
        bins=map_bins,
        min_count=map_min_count,
        mask=used,
    )
    fit_target = target if band is None else band(target)
    return FitData(states, force, target, fit_target, band, used, fmap, fit_on)


def shape_ranges(
    data: FitData, names: Sequence[str], shape: Mapping[str, float]
) -> dict[str, ShapeRange]:
    """Search ranges of the shape parameters the terms need and the user did not give."""
    states, used = data.states, data.used
    free = [name for name in shape_names(names) if name not in shape]
    if not free:
        return {}
    x, v = states.displacement[used], states.velocity[used]  # taken once for all
    return {name: default_shape_range(name, x, v, states.sample_rate) for name in free}


def fit_coverage(
    data: FitData, statistics, n_fitted: int, names: Sequence[str], request
) -> list[str]:
    """:func:`forcestate.fit.diagnostics.coverage_warnings` of a solved fit: too few rows
    for its ``n_fitted`` quantities, a friction floor (``request.sign_velocity_fraction``,
    with a sign term in ``names``) keeping little of the record, a map whose fitted cells
    hold few of the samples (``statistics``: the fit's :class:`FitStatistics`)."""
    from forcestate.fit.diagnostics import coverage_warnings

    friction = any(get_term(name).uses_sign for name in names)
    return coverage_warnings(
        statistics.n_used,
        n_fitted,
        on=statistics.on,
        n_used=int(np.count_nonzero(data.used)),
        n_valid=int(np.count_nonzero(data.states.valid_mask())),
        sign_fraction=request.sign_velocity_fraction if friction else None,
        fmap=data.fmap if statistics.on == "map" else None,
    )


def chunkable(data: FitData, names: Sequence[str]) -> bool:
    """Whether these terms' fit can run on per-chunk statistics (:func:`fit_chunked`): no
    memory term, on samples.  The caller checks the rest: terms given, no free shape
    parameter, batch-means covariance."""
    memoryless = all(get_term(name).group != Group.MEMORY for name in names)
    return memoryless and data.on == "samples"


def fit_chunked(
    data: FitData,
    names: tuple[str, ...],
    shape: dict[str, float],
    fit_mass: bool,
    uncertainty: bool,
) -> ChunkedFit:
    """:func:`forcestate.fit.gram.fit_in_chunks` of the terms (and the mass's x'' column).

    Without a band filter the design is built chunk by chunk; with one (a fitted mass) the
    filter runs over whole columns, so the filtered design is built once and sliced."""
    from forcestate.fit.gram import fit_in_chunks

    states = data.states
    acceleration = states.acceleration

    def built(lo, hi):
        piece = StateData(states.displacement[lo:hi], states.velocity[lo:hi], states.sample_rate)
        block = design_matrix(names, piece, shape)
        return np.column_stack([block, acceleration[lo:hi]]) if fit_mass else block

    if data.band is None:
        columns = built
    else:
        filtered = data.columns(names, shape, fit_mass)

        def columns(lo, hi):
            return filtered[lo:hi]

    return fit_in_chunks(
        columns,
        data.fit_target,
        data.used,
        (*names, *(("mass",) if fit_mass else ())),
        n_excluded=int(data.used.size - np.count_nonzero(data.used)),
        acceleration=None if fit_mass else acceleration,
        uncertainty=uncertainty,
    )
