"""The rule that decides whether a candidate term belongs in a force-state model.

A residual reduction alone is no evidence on clean data, or whenever the library
lacks the exact physics: the residual is then estimation and modelling error, and
an information criterion keeps adding terms that carry a millionth of the force.
A term (or a move of terms added or removed together, such as the friction pair)
is *relevant* on the fitted rows when all four tests hold for the set T that
contains it:

1. Evidence: the 95 % batch-means interval of every coefficient of the move (30
   contiguous batches, Student t with 29 degrees of freedom) excludes zero.
2. Effect size: its unique force e = sqrt(dRSS / n), the RMS force the fit loses
   when the move is removed and the other terms refitted (|c| times the RMS of the
   part of its column orthogonal to the others), is at least ``min_effect`` of the
   RMS transmitted force, and at least twice the force m that the stated mass
   uncertainty puts into the same direction (dM x'' projected on the move's unique
   columns, dM = mass_uncertainty * M): a mass error of that size moves the term
   by less than half its value.  With the mass fitted, m is not computed (the
   mass's own uncertainty is in the interval of test 1).
3. Out of sample: the contiguous-block cross-validated error (5 blocks, each
   predicted from a fit to the other four) is lower with the move than without.
4. Stable: refitted on each half of the record (the rising and the falling half of
   a modulated sine; in a joint fit the first and second half of every record),
   tests 1 and the effect floor of test 2 hold on both halves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import t as student_t

DEFAULT_MIN_EFFECT = 2.0e-3
MASS_MARGIN = 2.0
N_BATCHES = 30
N_FOLDS = 5


@dataclass(frozen=True)
class Evidence:
    """The four tests of one move on one candidate set.

    Attributes
    ----------
    coefficients : tuple of float
        Coefficients of the move's terms in the set containing it [SI].
    ci95 : tuple of (float, float)
        Their batch-means 95 % intervals.
    effect : float
        Unique force e / RMS F_T.
    mass_effect : float or None
        Force of the stated mass uncertainty along the move's unique direction /
        RMS F_T (None with the mass fitted).
    cv_gain : float
        1 - CV error with the move / CV error without it.
    halves : tuple of bool
        Tests 1 and the effect floor on the first and the second half.
    failed : tuple of str
        Names of the failed tests (``interval``, ``effect``, ``mass``, ``cv``,
        ``halves``); empty when the move is relevant.
    """

    coefficients: tuple
    ci95: tuple
    effect: float
    mass_effect: float | None
    cv_gain: float
    halves: tuple
    failed: tuple

    @property
    def relevant(self) -> bool:
        return not self.failed

    def margin(self, min_effect: float) -> float:
        """How far the move clears its weakest quantitative test (< 1: fails)."""
        ratios = [self.effect / min_effect]
        if self.mass_effect:
            ratios.append(self.effect / (MASS_MARGIN * self.mass_effect))
        for c, (lo, hi) in zip(self.coefficients, self.ci95, strict=True):
            half = 0.5 * (hi - lo)
            ratios.append(abs(c) / half if half > 0 else np.inf)
        return float(min(ratios))

    def to_dict(self) -> dict:
        return {
            "coefficients": [float(c) for c in self.coefficients],
            "ci95": [[float(lo), float(hi)] for lo, hi in self.ci95],
            "unique_force_fraction": float(self.effect),
            "mass_error_force_fraction": (
                None if self.mass_effect is None else float(self.mass_effect)
            ),
            "cv_gain": float(self.cv_gain),
            "stable_on_halves": [bool(h) for h in self.halves],
            "relevant": self.relevant,
            "failed": list(self.failed),
        }


@dataclass(frozen=True)
class Rows:
    """The fitted rows the tests run on, in record order.

    Attributes
    ----------
    half : ndarray of int, shape (n_rows,)
        0 or 1: the half of its record a row lies in.
    mass_force : ndarray, shape (n_rows,) or None
        dM x'' [N] on the rows (None with the mass fitted).
    min_effect : float
        Floor of the unique force as a fraction of the RMS transmitted force.
    has_extra : bool
        The last design column is always in the model (the acceleration, mass fitted).
    """

    half: np.ndarray
    mass_force: np.ndarray | None
    min_effect: float = DEFAULT_MIN_EFFECT
    has_extra: bool = False


def halves_of(positions: np.ndarray, groups: np.ndarray | None = None) -> np.ndarray:
    """Half label (0, 1) of each row: below or above its record's median position."""
    positions = np.asarray(positions, float)
    groups = np.zeros(positions.size, int) if groups is None else np.asarray(groups)
    half = np.zeros(positions.size, int)
    for g in np.unique(groups):
        member = groups == g
        half[member] = positions[member] > np.median(positions[member])
    return half


def _lstsq(design, target):
    scale = np.sqrt(np.mean(design**2, axis=0))
    scale = np.where(scale > 0, scale, 1.0)
    solution = np.linalg.lstsq(design / scale, target, rcond=None)[0]
    solution = solution / (scale if solution.ndim == 1 else scale[:, None])
    return solution, target - design @ solution


def _intervals(design, residual, coefficients, n_batches=N_BATCHES):
    """Batch-means 95 % intervals of least-squares coefficients (contiguous row batches)."""
    n, k = design.shape
    count = int(max(2, min(n_batches, n // 8)))
    scale = np.sqrt(np.mean(design**2, axis=0))
    scale = np.where(scale > 0, scale, 1.0)
    scaled = design / scale
    batch = np.minimum((np.arange(n) * count) // n, count - 1)
    sums = np.zeros((count, k))
    np.add.at(sums, batch, scaled * residual[:, None])
    centred = sums - sums.mean(axis=0)
    meat = count / (count - 1.0) * centred.T @ centred
    bread = np.linalg.pinv(scaled.T @ scaled)
    covariance = bread @ meat @ bread / np.outer(scale, scale)
    half = float(student_t.ppf(0.975, count - 1)) * np.sqrt(np.maximum(np.diag(covariance), 0))
    return np.column_stack([coefficients - half, coefficients + half])


def _transmitted_rms(design, coefficients, target, has_extra):
    force = target - design[:, -1] * coefficients[-1] if has_extra else target
    return float(np.sqrt(np.mean(force**2)))


def _interval_and_effect(design, target, move, has_extra, min_effect, rest=None):
    """(coefficients, intervals, effect, interval ok, effect ok) of a move on some rows."""
    coefficients, residual = _lstsq(design, target)
    rest = np.delete(design, move, axis=1) if rest is None else rest
    _, rest_residual = _lstsq(rest, target) if rest.shape[1] else (None, target)
    gain = max(float(rest_residual @ rest_residual - residual @ residual), 0.0)
    rms = _transmitted_rms(design, coefficients, target, has_extra)
    effect = np.sqrt(gain / target.size) / rms if rms > 0 else 0.0
    intervals = _intervals(design, residual, coefficients)[move]
    excludes = bool(np.all((intervals[:, 0] > 0) | (intervals[:, 1] < 0)))
    return coefficients, intervals, float(effect), excludes, bool(effect >= min_effect)


def _cv_error(design, target, n_folds=N_FOLDS):
    n = target.size
    fold = np.minimum((np.arange(n) * n_folds) // n, n_folds - 1)
    total = 0.0
    for k in range(n_folds):
        test = fold == k
        if design.shape[1]:
            solution, _ = _lstsq(design[~test], target[~test])
            error = target[test] - design[test] @ solution
        else:
            error = target[test]
        total += float(error @ error)
    return total


def _mass_effect(design, move, mass_force, rms):
    rest = np.delete(design, move, axis=1)
    unique = design[:, move]
    if rest.shape[1]:
        unique = unique - rest @ _lstsq(rest, unique)[0]
    scale = np.sqrt(np.mean(unique**2, axis=0))
    keep = scale > 1e-12 * max(float(scale.max(initial=0.0)), 1e-300)
    if not np.any(keep):
        return 0.0
    basis, _ = np.linalg.qr(unique[:, keep] / scale[keep])
    along = basis.T @ mass_force
    return float(np.sqrt(float(along @ along) / mass_force.size) / rms) if rms > 0 else 0.0


def evidence(
    design: np.ndarray, target: np.ndarray, move, rows: Rows, rest: np.ndarray | None = None
) -> Evidence:
    """The four tests of the columns ``move`` of ``design``.

    Parameters
    ----------
    design : ndarray, shape (n_rows, k)
        Columns of the candidate set (with the always-present column last when
        ``rows.has_extra``), rows in record order.
    target : ndarray, shape (n_rows,)
        Fitted force [N].
    move : sequence of int
        Column indices of the move under test.
    rows : Rows
        Halves, mass force and floor.
    rest : ndarray, shape (n_rows, k - len(move)), optional
        The design without the move, its shape parameters re-optimised (default:
        ``design`` without the move's columns).

    Returns
    -------
    Evidence
    """
    move = list(move)
    rest = np.delete(design, move, axis=1) if rest is None else rest
    coefficients, intervals, effect, excludes, above = _interval_and_effect(
        design, target, move, rows.has_extra, rows.min_effect, rest
    )
    rms = _transmitted_rms(design, _lstsq(design, target)[0], target, rows.has_extra)
    failed = []
    if not excludes:
        failed.append("interval")
    if not above:
        failed.append("effect")
    mass_effect = None
    if rows.mass_force is not None:
        mass_effect = _mass_effect(design, move, rows.mass_force, rms)
        if effect < MASS_MARGIN * mass_effect:
            failed.append("mass")
    with_move, without = _cv_error(design, target), _cv_error(rest, target)
    cv_gain = 1.0 - with_move / without if without > 0 else 0.0
    if not cv_gain > 0:
        failed.append("cv")
    halves = []
    for h in (0, 1):
        member = rows.half == h
        if np.count_nonzero(member) <= 2 * design.shape[1]:
            halves.append(False)
            continue
        *_, ok_interval, ok_effect = _interval_and_effect(
            design[member], target[member], move, rows.has_extra, rows.min_effect, rest[member]
        )
        halves.append(ok_interval and ok_effect)
    if not all(halves):
        failed.append("halves")
    return Evidence(
        tuple(float(c) for c in coefficients[move]),
        tuple((float(lo), float(hi)) for lo, hi in intervals),
        effect,
        mass_effect,
        float(cv_gain),
        tuple(halves),
        tuple(failed),
    )
