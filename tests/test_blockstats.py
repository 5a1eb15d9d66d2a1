"""Per-block sufficient statistics of the selection against direct row computations."""

from __future__ import annotations

import numpy as np
from scipy.stats import t as student_t

from forcestate.fit.blockstats import Blocks, ColumnStats, rss, solve
from forcestate.fit.relevance import Rows, evidence, halves_of
from forcestate.fit.selection import STICK_RESOLUTION, stick_velocity_scale


def _problem(n=3000, seed=5):
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 40, n)
    x, v = np.sin(t), np.cos(1.3 * t)
    design = np.column_stack([x, v, x**3, np.sign(v)])
    noise = np.convolve(rng.standard_normal(n + 9), np.ones(10) / 10, mode="valid")
    return design, 50 * x + 2 * v + 3 * x**3 + 0.3 * noise


def test_subset_fits_equal_lstsq_on_the_rows():
    design, target = _problem()
    blocks = Blocks(halves_of(np.arange(target.size)))
    stats = ColumnStats(blocks, ["a", "b", "c", "d", "y"], [np.column_stack([design, target])])
    for subset in (["a"], ["a", "c"], ["b", "d", "a"], ["a", "b", "c", "d"]):
        G, g, yy = stats.total(subset, "y")
        coefficients, keep = solve(G, g, target.size)
        columns = design[:, ["abcd".index(k) for k in subset]]
        direct, residual, *_ = np.linalg.lstsq(columns, target, rcond=None)
        np.testing.assert_allclose(coefficients, direct, rtol=1e-9, atol=1e-12, err_msg=subset)
        np.testing.assert_allclose(
            rss(G, g, yy, coefficients), residual[0], rtol=1e-9, atol=0.0, err_msg=subset
        )
        assert keep.all()


def test_collinear_column_is_dropped():
    design, target = _problem()
    twice = np.column_stack([design[:, 0], 2 * design[:, 0], design[:, 1]])
    stats = ColumnStats(
        Blocks(np.zeros(target.size, int)), ["a", "2a", "b", "y"], [twice, target[:, None]]
    )
    G, g, _ = stats.total(["a", "2a", "b"], "y")
    coefficients, keep = solve(G, g, target.size)
    assert keep.tolist() == [True, False, True]
    direct = np.linalg.lstsq(twice[:, [0, 2]], target, rcond=None)[0]
    np.testing.assert_allclose(coefficients[[0, 2]], direct, rtol=1e-9, atol=0.0, err_msg="kept")


def _textbook_batch_means(design, target, count=30):
    """Batch-means 95 % intervals written out on the rows (as in fit.uncertainty)."""
    n = target.size
    c = np.linalg.lstsq(design, target, rcond=None)[0]
    r = target - design @ c
    batch = np.minimum((np.arange(n) * count) // n, count - 1)
    scores = np.array([design[batch == b].T @ r[batch == b] for b in range(count)])
    centred = scores - scores.mean(axis=0)
    meat = count / (count - 1) * centred.T @ centred
    bread = np.linalg.inv(design.T @ design)
    half = student_t.ppf(0.975, count - 1) * np.sqrt(np.diag(bread @ meat @ bread))
    return np.column_stack([c - half, c + half])


def _textbook_cv(design, target, folds=5):
    n = target.size
    fold = np.minimum((np.arange(n) * folds) // n, folds - 1)
    total = 0.0
    for k in range(folds):
        test = fold == k
        c = np.linalg.lstsq(design[~test], target[~test], rcond=None)[0]
        total += float(np.sum((target[test] - design[test] @ c) ** 2))
    return total


def test_evidence_intervals_and_cv_equal_the_textbook_on_rows():
    design, target = _problem()
    n = target.size
    rows = Rows(halves_of(np.arange(n)), None)
    found = evidence(design, target, [2], rows)
    expected = _textbook_batch_means(design, target)[2]
    np.testing.assert_allclose(found.ci95[0], expected, rtol=1e-8, atol=0.0, err_msg="ci95")
    rest = np.delete(design, 2, axis=1)
    gain = 1 - _textbook_cv(design, target) / _textbook_cv(rest, target)
    np.testing.assert_allclose(found.cv_gain, gain, rtol=1e-8, atol=1e-12, err_msg="cv gain")
    half = rows.half == 0  # the first half alone: 30 batches of its own rows
    alone = evidence(design[half], target[half], [2], Rows(np.zeros(half.sum(), int), None))
    assert found.halves[0] == (alone.effect >= rows.min_effect and "interval" not in alone.failed)


def test_stick_velocity_scale_has_a_resolution_floor():
    velocity = np.sin(np.linspace(0, 20, 2000))
    used = np.ones(velocity.size, bool)
    peak = np.max(np.abs(velocity))
    assert stick_velocity_scale(velocity, used, None) is None
    np.testing.assert_allclose(
        stick_velocity_scale(velocity, used, 1e-12), STICK_RESOLUTION * peak, rtol=1e-12, atol=0
    )
    assert stick_velocity_scale(velocity, used, 0.05) == 0.05


def test_shape_columns_built_cell_by_cell_equal_direct_products():
    """Columns at shape values (a deadband at several half-widths) from a row-range
    builder (``prepare``: a grid in one pass, no full-length rows) against per-cell
    products of the whole columns computed directly, and against the whole-column
    builder."""
    design, target = _problem()
    x = design[:, 0]
    blocks = Blocks(halves_of(np.arange(target.size)))

    def deadband(key, start=0, stop=None):
        half = key[1]
        rows = x[start:stop]
        return np.where(rows > half, rows - half, np.where(rows < -half, rows + half, 0.0))

    base = [design[:, :2], target[:, None]]
    keys = ["a", "b", "y"]
    chunked = ColumnStats(blocks, keys, base, deadband, chunked=True)
    whole = ColumnStats(blocks, keys, base, lambda key: deadband(key), chunked=False)
    grid = [("db", h) for h in (0.05, 0.2, 0.5)]
    chunked.prepare([["a", key, "y"] for key in grid])
    cells = list(zip(blocks.starts, blocks.stops, strict=True))
    for key in grid:
        column = deadband(key)
        for other, values in (("a", design[:, 0]), ("b", design[:, 1]), ("y", target)):
            direct = np.array([column[s:e] @ values[s:e] for s, e in cells])
            np.testing.assert_allclose(
                chunked.gram([key, other], "y")[0][:, 0, 1],
                direct,
                rtol=1e-12,
                atol=1e-12,
                err_msg=f"{key} x {other} per cell [1]",
            )
        both = [key, ("db", 0.3)]  # a pair of two shape columns, asked for later
        for stats in (chunked, whole):
            G = stats.total([*both, "b"], "y")[0]
            other = deadband(("db", 0.3))
            np.testing.assert_allclose(
                G[0, 1], column @ other, rtol=1e-12, atol=0, err_msg=f"{both} total [1]"
            )
        np.testing.assert_array_equal(
            chunked.total([*both, "b"], "y")[0],
            whole.total([*both, "b"], "y")[0],
            err_msg="cell by cell and whole columns: the same dot products",
        )
