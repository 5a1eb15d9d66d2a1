"""Warnings about a fit: rank, conditioning, friction, shape bounds, correlations, selection."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from forcestate.fit.linear import LinearFit
from forcestate.fit.separable import SeparableFit
from forcestate.fit.uncertainty import Uncertainty
from forcestate.terms import get_term, unit_of

__all__ = [
    "CONDITION_WARNING",
    "CORRELATION_WARNING",
    "MIN_KEPT_SHARE",
    "MIN_ROWS_PER_PARAMETER",
    "correlation_warnings",
    "coverage_warnings",
    "design_warnings",
    "fit_warnings",
    "friction_warnings",
    "motion_frequency",
    "rms_frequency",
    "selection_warnings",
    "velocity_reversals",
]

CONDITION_WARNING = 1.0e4  # scaled-design condition number above which a warning is given
CORRELATION_WARNING = 0.995
MIN_ROWS_PER_PARAMETER = 10  # fewer fit rows (samples or map cells) a parameter: a warning
MIN_KEPT_SHARE = 0.1  # the sign-velocity floor keeps less of the valid samples: a warning
MIN_MAPPED_SHARE = 0.5  # the map's fitted cells hold less of the used samples: a warning


def velocity_reversals(velocity: np.ndarray, used: np.ndarray) -> int:
    """Sign changes of the non-zero velocities [m/s] among the used samples (walked in
    chunks: no copies of the record)."""
    count, last, step = 0, 0.0, 1 << 16
    for lo in range(0, velocity.size, step):
        signs = np.sign(velocity[lo : lo + step][used[lo : lo + step]])
        signs = signs[signs != 0]
        if signs.size:
            count += int(np.count_nonzero(np.diff(signs))) + int(last != 0 and signs[0] != last)
            last = signs[-1]
    return count


def rms_frequency(sum_vv: float, sum_xx: float) -> float:
    """sqrt(sum x'^2 / sum x^2) / (2 pi) [Hz] from the sums over the used rows (NaN when
    sum x^2 is 0): a sine's frequency, Rice's mean zero-crossing rate of a random motion."""
    return float(np.sqrt(sum_vv / sum_xx) / (2.0 * np.pi)) if sum_xx > 0 else float("nan")


def motion_frequency(displacement: np.ndarray, velocity: np.ndarray, used: np.ndarray) -> float:
    """The error analysis's test frequency [Hz]: :func:`rms_frequency` of the used samples.

    One definition for every engine: the streamed engines add sum x^2 and sum x'^2 of
    each chunk's used rows (:meth:`forcestate.stream.source.FitSums.motion_frequency`),
    so the value is the same whatever the chunking, at O(n) cost with no spectrum.

    Parameters
    ----------
    displacement, velocity : ndarray, shape (n_samples,)
        Estimated x [m] and x' [m/s].
    used : ndarray of bool, shape (n_samples,)
        The fitted samples.
    """
    sum_xx = sum_vv = 0.0
    step = 1 << 16  # walked in chunks: no copies of the record
    for lo in range(0, displacement.size, step):
        keep = used[lo : lo + step]
        x, v = displacement[lo : lo + step][keep], velocity[lo : lo + step][keep]
        sum_xx, sum_vv = sum_xx + float(x @ x), sum_vv + float(v @ v)
    return rms_frequency(sum_vv, sum_xx)


def selection_warnings(selection, names: Sequence[str], errors: Uncertainty | None) -> list[str]:
    """A term chosen by ``terms="auto"`` whose final 95 % interval contains zero."""
    if selection is None or errors is None:
        return []
    out = []
    for name in names:
        low, high = errors.of(name)[1]
        if low <= 0.0 <= high:
            out.append(f"selected term {name}: its 95 % interval contains zero")
    return out


def design_warnings(rank: int, condition: float, n_labels: int) -> list[str]:
    """Rank deficiency and ill-conditioning of the column-scaled design (every engine)."""
    warnings = []
    if rank < n_labels:
        warnings.append(
            f"the design is rank deficient ({rank} of {n_labels}): some "
            "terms are not identifiable from these data"
        )
    if condition > CONDITION_WARNING:
        warnings.append(
            f"the design is ill-conditioned (condition number {condition:.3g} of the "
            "column-scaled design): the coefficients trade off against each other"
        )
    return warnings


def friction_warnings(names: Sequence[str], reversals: int) -> list[str]:
    """Sign (friction) terms fitted on fewer than 2 velocity reversals (every engine;
    ``reversals`` from :func:`velocity_reversals` or the streamed sums' count)."""
    sign_terms = [n for n in names if get_term(n).uses_sign]
    if sign_terms and reversals < 2:
        return [
            f"friction term(s) {', '.join(sign_terms)} not identifiable: the fitted "
            f"samples have {reversals} velocity reversal(s)"
        ]
    return []


def _shape_warnings(shape_fit: SeparableFit | None) -> list[str]:
    if shape_fit is None:
        return []
    return [
        f"shape parameter {search.name} = {search.value:.4g} "
        f"{unit_of(search.name)} is at its search bound "
        f"[{search.lower:.4g}, {search.upper:.4g}]; it is poorly determined"
        for search in shape_fit.searches
        if search.at_bound and not (search.name == "x_db" and search.value <= 0)
    ] + list(shape_fit.warnings)


def correlation_warnings(errors: Uncertainty | None) -> list[str]:
    """Pairs of fitted quantities correlated beyond ``CORRELATION_WARNING`` (every engine)."""
    if errors is None:
        return []
    warnings = []
    corr = errors.correlation
    for i, a in enumerate(errors.names):
        for j in range(i + 1, len(errors.names)):
            if abs(corr[i, j]) > CORRELATION_WARNING:
                warnings.append(
                    f"{a} and {errors.names[j]} are correlated {corr[i, j]:+.4f}: "
                    "the data hardly separate them"
                )
    return warnings


def coverage_warnings(
    n_rows: int,
    n_params: int,
    *,
    on: str,
    n_used: int,
    n_valid: int,
    sign_fraction: float | None,
    fmap=None,
) -> list[str]:
    """Fits resting on too few rows, or on a small part of the record (every fit on samples
    or on the map, in memory).

    Parameters
    ----------
    n_rows : int
        Rows of the fit: samples, or map cells of at least ``min_count`` samples.
    n_params : int
        Fitted quantities (coefficients, a fitted mass, free shape parameters).
    on : str
        ``"samples"`` or ``"map"``.
    n_used : int
        Samples that entered the fit (on the map: that were mapped).
    n_valid : int
        Samples past the estimators' transients.
    sign_fraction : float or None
        The sign-velocity fraction when a friction term set a velocity floor, else None.
    fmap : ForceStateMap, optional
        The map of a fit on the map (its cells' counts).
    """
    warnings = []
    what = "map cells" if on == "map" else "samples"
    if n_rows < MIN_ROWS_PER_PARAMETER * n_params:
        warnings.append(
            f"the fit rests on {n_rows} {what} for {n_params} fitted quantities (fewer than "
            f"{MIN_ROWS_PER_PARAMETER} each): its values and intervals are unreliable"
        )
    if sign_fraction is not None and n_valid > 0 and n_used < MIN_KEPT_SHARE * n_valid:
        warnings.append(
            f"the friction velocity floor ({sign_fraction:g} of max |x'|) keeps "
            f"{n_used} of {n_valid} samples ({100 * n_used / n_valid:.3g} %): the fit sees "
            "only the fastest part of the motion (lower the sign-velocity fraction)"
        )
    if on == "map" and fmap is not None:
        count = np.asarray(fmap.count)
        mapped = int(count[count >= fmap.min_count].sum())
        total = int(count.sum())
        if total > 0 and mapped < MIN_MAPPED_SHARE * total:
            holes = 100.0 * float(np.mean(count < fmap.min_count))
            warnings.append(
                f"the fit on the map uses {n_rows} cells holding {mapped} of the {total} "
                f"mapped samples ({holes:.1f} % of the {count.size} cells are holes, fewer "
                f"than {fmap.min_count} samples): too fine a grid for these data (fewer bins)"
            )
    return warnings


def fit_warnings(
    fit: LinearFit,
    labels: Sequence[str],
    names: Sequence[str],
    velocity: np.ndarray,
    used: np.ndarray,
    shape_fit: SeparableFit | None,
    errors: Uncertainty | None,
) -> list[str]:
    """Warnings about the fit: rank, conditioning, friction, shape bounds, correlations."""
    warnings = design_warnings(fit.rank, fit.statistics.condition_number, len(labels))
    warnings += friction_warnings(names, velocity_reversals(velocity, used))
    return warnings + _shape_warnings(shape_fit) + correlation_warnings(errors)
