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

from forcestate.fit.blockstats import Blocks, ColumnStats, rss, solve
from forcestate.fit.student import t_quantile

DEFAULT_MIN_EFFECT = 2.0e-3
MASS_MARGIN = 2.0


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
    if positions.size and groups.min() == groups.max():  # one record: no masks
        return (positions > np.median(positions)).astype(int)
    half = np.zeros(positions.size, int)
    for g in np.unique(groups):
        member = groups == g
        half[member] = positions[member] > np.median(positions[member])
    return half


@dataclass(frozen=True)
class _Sums:
    """Summed statistics of one column set over some cells."""

    G: np.ndarray
    g: np.ndarray
    yy: float
    n: float

    @classmethod
    def of(cls, cells, G, g, yy, count):
        return cls(G[cells].sum(axis=0), g[cells].sum(axis=0), float(yy[cells].sum()), count)

    def fit(self):
        coefficients, _ = solve(self.G, self.g, self.n)
        return coefficients, rss(self.G, self.g, self.yy, coefficients)


def _intervals(G, g, batch, coefficients, cells):
    """Batch-means 95 % intervals from the per-cell statistics of ``cells``."""
    labels, inverse = np.unique(batch[cells], return_inverse=True)
    count = labels.size
    k = coefficients.size
    scores = np.zeros((count, k))
    np.add.at(scores, inverse, g[cells] - G[cells] @ coefficients)
    total = G[cells].sum(axis=0)
    scale = np.sqrt(np.maximum(np.diag(total), 0.0))
    scale = np.where(scale > 0, scale, 1.0)
    centred = (scores - scores.mean(axis=0)) / scale
    meat = count / max(count - 1.0, 1.0) * centred.T @ centred
    bread = np.linalg.pinv(total / np.outer(scale, scale))
    covariance = bread @ meat @ bread / np.outer(scale, scale)
    quantile = t_quantile(max(count - 1, 1), 0.975)
    half = quantile * np.sqrt(np.maximum(np.diag(covariance), 0.0))
    return np.column_stack([coefficients - half, coefficients + half])


def _transmitted_rms(sums: _Sums, coefficients, has_extra) -> float:
    """RMS of the target with the always-present (last) column's force taken off."""
    power = sums.yy
    if has_extra:
        c = coefficients[-1]
        power = sums.yy - 2 * c * sums.g[-1] + c * c * sums.G[-1, -1]
    return float(np.sqrt(max(power, 0.0) / max(sums.n, 1.0)))


def _wald_gain(G, coefficients, move) -> float:
    """RSS lost by removing the columns ``move``: c_M' [(G^-1)_MM]^-1 c_M."""
    scale = np.sqrt(np.maximum(np.diag(G), 0.0))
    scale = np.where(scale > 0, scale, 1.0)
    inverse = np.linalg.pinv(G / np.outer(scale, scale), rcond=1e-13, hermitian=True)
    c = (coefficients * scale)[move]
    block = inverse[np.ix_(move, move)]
    return float(max(c @ np.linalg.lstsq(block, c, rcond=1e-13)[0], 0.0))


def _interval_and_effect(full, rest, cells, move, has_extra, min_effect, blocks, batch, same):
    """(coefficients, intervals, effect, interval ok, effect ok, rms) of a move on ``cells``.

    ``batch`` labels the cells' batches of the interval.
    """
    count = float(blocks.count[cells].sum())
    a, b = _Sums.of(cells, *full, count), _Sums.of(cells, *rest, count)
    coefficients, rss_full = a.fit()
    if same:  # rest = the set without the move: the Wald form, free of cancellation
        gain = _wald_gain(a.G, coefficients, move)
    else:
        _, rss_rest = b.fit() if b.g.size else (None, b.yy)
        gain = max(rss_rest - rss_full, 0.0)
    rms = _transmitted_rms(a, coefficients, has_extra)
    effect = float(np.sqrt(gain / count) / rms) if rms > 0 else 0.0
    intervals = _intervals(full[0], full[1], batch, coefficients, cells)[move]
    excludes = bool(np.all((intervals[:, 0] > 0) | (intervals[:, 1] < 0)))
    return coefficients, intervals, effect, excludes, bool(effect >= min_effect), rms


def _cv_error(stats, blocks) -> float:
    """Summed squared error of each fold predicted from a fit to the other folds."""
    G, g, yy = stats
    total = 0.0
    for fold in np.unique(blocks.fold):
        test = blocks.fold == fold
        if g.shape[1]:
            train = _Sums.of(~test, G, g, yy, float(blocks.count[~test].sum()))
            coefficients, _ = train.fit()
            total += rss(G[test].sum(0), g[test].sum(0), float(yy[test].sum()), coefficients)
        else:
            total += float(yy[test].sum())
    return total


def _mass_effect(stats, keys, move, mass_key, rms, n):
    """RMS of the mass-error force along the move's unique direction / RMS F_T.

    The squared norm of the projection of dM x'' on the part of the move's columns
    orthogonal to the others: the Wald form of regressing dM x'' on the set.
    """
    G, g, _ = stats.gram(list(keys), mass_key)
    total = G.sum(axis=0)
    coefficients, _ = solve(total, g.sum(axis=0), n)
    along = _wald_gain(total, coefficients, move)
    return float(np.sqrt(along / n) / rms) if rms > 0 else 0.0


def evidence_from_stats(stats, keys, rest_keys, move, target_key, rows, mass_key=None):
    """The four tests of ``move`` from per-cell statistics (see :func:`evidence`).

    Parameters
    ----------
    stats : forcestate.fit.blockstats.ColumnStats
        Statistics of the columns and the target on the fitted rows.
    keys, rest_keys : sequence
        Column keys of the set with the move (always-present column last when
        ``rows.has_extra``) and of the set without it (shapes re-optimised).
    move : sequence of int
        Positions of the move's columns in ``keys``.
    target_key, mass_key : hashable
        Keys of the target and of the mass-error force (None: no mass test).
    rows : Rows
        The floor and whether the last column is always present.
    """
    move = list(move)
    blocks = stats.blocks
    same = list(rest_keys) == [k for j, k in enumerate(keys) if j not in move]
    full, rest = stats.gram(keys, target_key), stats.gram(rest_keys, target_key)
    everything = np.arange(blocks.n_cells)
    coefficients, intervals, effect, excludes, above, rms = _interval_and_effect(
        full, rest, everything, move, rows.has_extra, rows.min_effect, blocks, blocks.batch, same
    )
    failed = [] if excludes else ["interval"]
    if not above:
        failed.append("effect")
    mass_effect = None
    if mass_key is not None:
        mass_effect = _mass_effect(stats, list(keys), move, mass_key, rms, blocks.n_rows)
        if effect < MASS_MARGIN * mass_effect:
            failed.append("mass")
    with_move, without = _cv_error(full, blocks), _cv_error(rest, blocks)
    cv_gain = 1.0 - with_move / without if without > 0 else 0.0
    if not cv_gain > 0:
        failed.append("cv")
    halves = []
    for h in (0, 1):
        cells = np.flatnonzero(blocks.half == h)
        if blocks.count[cells].sum() <= 2 * len(keys):
            halves.append(False)
            continue
        *_, ok_interval, ok_effect, _ = _interval_and_effect(
            full, rest, cells, move, rows.has_extra, rows.min_effect, blocks, blocks.fine, same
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
        Computed from the per-block statistics of the columns
        (:mod:`forcestate.fit.blockstats`), as in the selection.
    """
    move = list(move)
    design = np.asarray(design, float)
    base = {("design", j): design[:, j] for j in range(design.shape[1])}
    keys = [("design", j) for j in range(design.shape[1])]
    if rest is None:
        rest_keys = [k for j, k in enumerate(keys) if j not in move]
    else:
        rest = np.asarray(rest, float)
        base.update({("rest", j): rest[:, j] for j in range(rest.shape[1])})
        rest_keys = [("rest", j) for j in range(rest.shape[1])]
    base["target"] = np.asarray(target, float)
    if rows.mass_force is not None:
        base["mass"] = np.asarray(rows.mass_force, float)
    stats = ColumnStats(Blocks(rows.half), list(base), [np.column_stack(list(base.values()))])
    mass_key = "mass" if rows.mass_force is not None else None
    return evidence_from_stats(stats, keys, rest_keys, move, "target", rows, mass_key)
