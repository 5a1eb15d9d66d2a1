"""Transmitted force and the force-state map."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from forcestate.errors import InputError
from forcestate.forcemap import cell_index, force_state_map, grid_edges, transmitted_force


def test_transmitted_force_is_applied_minus_inertial():
    np.testing.assert_allclose(
        transmitted_force([3.0, 1.0], [2.0, -1.0], 0.5),
        [2.0, 1.5],
        rtol=0,
        atol=0,
        err_msg="F - M a [N]",
    )


def test_cells_hold_mean_count_std_and_holes_are_not_filled():
    x = np.array([0.1, 0.1, 0.1, 0.9, 0.9])
    v = np.array([0.1, 0.1, 0.1, 0.9, 0.9])
    f = np.array([1.0, 2.0, 3.0, 10.0, 20.0])
    fmap = force_state_map(
        x, v, f, edges=(np.array([0, 0.5, 1.0]), np.array([0, 0.5, 1.0])), min_count=3
    )
    np.testing.assert_array_equal(fmap.count, [[3, 0], [0, 2]])
    np.testing.assert_allclose(fmap.mean[0, 0], 2.0, rtol=1e-12, atol=0, err_msg="cell mean")
    np.testing.assert_allclose(fmap.std[0, 0], 1.0, rtol=1e-12, atol=0, err_msg="cell std")
    assert np.isnan(fmap.mean[1, 1]), "a 2-sample cell is a hole at min_count=3"
    assert np.isnan(fmap.mean[0, 1]), "an empty cell is a hole"
    np.testing.assert_array_equal(fmap.holes, [[False, True], [True, True]])


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), split=st.integers(1, 199))
def test_maps_of_two_parts_merge_into_the_map_of_the_whole(seed, split):
    rng = np.random.default_rng(seed)
    x, v, f = rng.normal(size=(3, 200))
    edges = grid_edges(x, v, (6, 5))
    whole = force_state_map(x, v, f, edges=edges)
    parts = force_state_map(x[:split], v[:split], f[:split], edges=edges).merged(
        force_state_map(x[split:], v[split:], f[split:], edges=edges)
    )
    np.testing.assert_array_equal(parts.count, whole.count)
    np.testing.assert_allclose(
        parts.total, whole.total, rtol=1e-12, atol=1e-12, err_msg="per-cell sums of F_T [N]"
    )
    np.testing.assert_allclose(
        parts.total_squares,
        whole.total_squares,
        rtol=1e-12,
        atol=1e-12,
        err_msg="per-cell sums of F_T^2 [N^2]",
    )
    assert parts.min_count == whole.min_count
    np.testing.assert_array_equal(parts.displacement_edges, edges[0])
    np.testing.assert_array_equal(parts.velocity_edges, edges[1])
    assert int(whole.count.sum()) == 200, "every sample falls in the grid spanning the data"


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), min_count=st.integers(1, 12))
def test_map_equals_scipy_binned_statistics(seed, min_count):
    from scipy.stats import binned_statistic_2d

    rng = np.random.default_rng(seed)
    x = 1e-3 * rng.normal(size=400)  # m
    v = 5e-2 * rng.normal(size=400)  # m/s
    f = 1e5 * x + rng.normal(size=400)  # N
    fmap = force_state_map(x, v, f, bins=(7, 5), min_count=min_count)
    edges = [fmap.displacement_edges, fmap.velocity_edges]
    count = binned_statistic_2d(x, v, f, "count", bins=edges).statistic
    mean = binned_statistic_2d(x, v, f, "mean", bins=edges).statistic

    def sample_std(values):
        return np.std(values, ddof=1) if values.size > 1 else np.nan

    std = binned_statistic_2d(x, v, f, sample_std, bins=edges).statistic
    np.testing.assert_array_equal(fmap.count, count)
    holes = count < min_count
    np.testing.assert_array_equal(fmap.holes, holes)
    np.testing.assert_allclose(
        fmap.mean, np.where(holes, np.nan, mean), rtol=1e-9, atol=1e-9, err_msg="mean [N]"
    )
    np.testing.assert_allclose(
        fmap.std,
        np.where(holes | (count < 2), np.nan, std),
        rtol=1e-6,
        atol=1e-9,
        err_msg="std [N] (from sums of squares: 1e-6)",
    )
    assert fmap.hole_fraction == holes.mean()
    rows = fmap.to_rows()
    assert len(rows) == 35
    centres = np.add.outer(edges[0][:-1], np.zeros(5)) + np.diff(edges[0])[:, None] / 2
    for (xc, vc, n, m, s, hole), xi, vi, ni, mi, si, hi in zip(
        rows,
        centres.ravel(),
        np.tile(0.5 * (edges[1][1:] + edges[1][:-1]), 7),
        count.ravel(),
        fmap.mean.ravel(),
        fmap.std.ravel(),
        holes.ravel(),
        strict=True,
    ):
        np.testing.assert_allclose([xc, vc], [xi, vi], rtol=1e-12, atol=0, err_msg="centres")
        assert n == ni and hole == hi and (m == mi or (np.isnan(m) and np.isnan(mi)))
        assert s == si or (np.isnan(s) and np.isnan(si))
    # the edges span the data with a relative margin of 1e-9
    assert edges[0][0] < x.min() and edges[0][-1] > x.max()
    np.testing.assert_allclose(
        [edges[0][0], edges[0][-1]],
        [x.min(), x.max()],
        rtol=0,
        atol=1e-8 * np.ptp(x),
        err_msg="grid edges [m]",
    )
    data = fmap.to_dict()
    assert data["shape"] == [7, 5] and data["min_count"] == min_count
    assert data["displacement_range"] == {"value": [edges[0][0], edges[0][-1]], "unit": "m"}
    assert data["velocity_range"] == {"value": [edges[1][0], edges[1][-1]], "unit": "m/s"}
    assert fmap.summary() == (
        f"force-state map 7 x 5 cells, 400 samples, {100 * holes.mean():.1f} % holes "
        f"(cells with < {min_count} samples)"
    )


def test_samples_outside_the_grid_and_bad_arguments():
    edges = (np.array([0.0, 1.0, 2.0]), np.array([0.0, 1.0]))
    index = cell_index(np.array([-0.1, 0.0, 1.5, 2.0, 0.5]), np.array([0.5] * 4 + [1.0]), *edges)
    np.testing.assert_array_equal(index, [-1, 0, 1, -1, -1])
    fmap = force_state_map(np.array([0.5, 3.0]), np.array([0.5, 0.5]), np.ones(2), edges=edges)
    assert int(fmap.count.sum()) == 1
    with pytest.raises(InputError) as error:
        force_state_map(np.zeros(3), np.zeros(3), np.zeros(3), min_count=0)
    assert str(error.value) == "min_count must be at least 1"
    other = force_state_map(np.zeros(3), np.zeros(3), np.zeros(3), bins=2)
    with pytest.raises(InputError) as error:
        fmap.merged(other)
    assert str(error.value) == "force-state maps on different grids cannot be merged"
    # a constant record still gets a grid of non-zero width around it
    x_edges, v_edges = grid_edges(np.full(4, 2.0), np.zeros(4), 3)
    assert x_edges.size == 4 and x_edges[0] < 2.0 < x_edges[-1] and v_edges[0] < 0 < v_edges[-1]


def test_merge_keeps_min_count_and_dict_names_the_hole_fraction():
    rng = np.random.default_rng(12)
    x, v, f = rng.normal(size=(3, 300))
    edges = grid_edges(x, v, (4, 4))
    first = force_state_map(x[:100], v[:100], f[:100], edges=edges, min_count=7)
    second = force_state_map(x[100:], v[100:], f[100:], edges=edges, min_count=7)
    merged = first.merged(second)
    assert merged.min_count == 7
    whole = force_state_map(x, v, f, edges=edges, min_count=7)
    np.testing.assert_array_equal(merged.holes, whole.holes)
    data = merged.to_dict()
    assert data["hole_fraction"] == float(np.mean(whole.count < 7))


def test_grid_margin_is_relative_to_the_span():
    # x in [-3, 1]: span 4 m, so the pad is 1e-9 * 4 m on each side
    x_edges, _ = grid_edges(np.array([-3.0, 1.0]), np.array([0.0, 1.0]), 4)
    np.testing.assert_allclose(
        [x_edges[0], x_edges[-1]],
        [-3.0 - 4e-9, 1.0 + 4e-9],
        rtol=1e-15,
        atol=0,
        err_msg="padded grid edges [m]",
    )


def test_cell_index_equals_a_binary_search_of_the_edges_including_values_on_edges():
    from forcestate.forcemap import cell_index, grid_edges

    rng = np.random.default_rng(11)
    for _ in range(20):
        n = int(rng.integers(50, 200_000))
        x, v = rng.normal(0, rng.uniform(1e-6, 1), n), rng.normal(0, 1, n)
        ex, ev = grid_edges(x, v, (int(rng.integers(1, 40)), int(rng.integers(1, 40))))
        x[: ex.size] = ex  # every edge itself, and points outside the grid
        v[: ev.size] = ev
        x[-2:], v[-2:] = (ex[0] - 1.0, ex[-1] + 1.0), (ev[-1] + 1.0, ev[0] - 1.0)
        ix = np.searchsorted(ex, x, side="right") - 1
        iv = np.searchsorted(ev, v, side="right") - 1
        inside = (ix >= 0) & (ix < ex.size - 1) & (iv >= 0) & (iv < ev.size - 1)
        expected = np.where(inside, ix * (ev.size - 1) + iv, -1)
        np.testing.assert_array_equal(cell_index(x, v, ex, ev), expected, err_msg="cell index")


def test_a_masked_map_equals_the_map_of_the_indexed_samples():
    from forcestate.forcemap import force_state_map

    rng = np.random.default_rng(12)
    n = 200_003
    x, v = rng.normal(0, 1e-3, n), rng.normal(0, 0.1, n)
    force = 1e5 * x + 20 * v + rng.standard_normal(n)
    mask = rng.random(n) > 0.3
    whole = force_state_map(x[mask], v[mask], force[mask], bins=(17, 23))
    masked = force_state_map(x, v, force, bins=(17, 23), mask=mask)
    np.testing.assert_array_equal(masked.count, whole.count, err_msg="cell counts")
    np.testing.assert_allclose(
        masked.total, whole.total, rtol=1e-12, atol=1e-9, err_msg="cell force sums [N]"
    )
    np.testing.assert_allclose(
        masked.total_squares, whole.total_squares, rtol=1e-12, err_msg="cell sums of squares [N^2]"
    )
    np.testing.assert_array_equal(masked.displacement_edges, whole.displacement_edges)


def test_a_masked_map_on_uneven_edges_equals_the_map_of_the_kept_samples():
    """The compiled pass skips masked samples and bins by search on uneven edges: the same
    sums as numpy's bincount of the kept samples' searchsorted cells."""
    rng = np.random.default_rng(11)
    x, v, f = rng.normal(size=(3, 50_000))
    keep = rng.random(50_000) > 0.3
    x_edges = np.array([-4.0, -1.0, -0.2, 0.0, 0.5, 4.0])  # uneven
    v_edges = np.linspace(-4.0, 4.0, 8)
    fmap = force_state_map(x, v, f, edges=(x_edges, v_edges), mask=keep)
    ix = np.searchsorted(x_edges, x[keep], side="right") - 1
    iv = np.searchsorted(v_edges, v[keep], side="right") - 1
    inside = (ix >= 0) & (ix < 5) & (iv >= 0) & (iv < 7)
    cell = (ix * 7 + iv)[inside]
    np.testing.assert_array_equal(fmap.count.ravel(), np.bincount(cell, minlength=35))
    np.testing.assert_allclose(
        fmap.total.ravel(),
        np.bincount(cell, weights=f[keep][inside], minlength=35),
        rtol=1e-12,
        atol=1e-9,
        err_msg="per-cell sums of F_T [N]",
    )
    with pytest.raises(InputError, match="differ in length"):
        force_state_map(x, v, f, edges=(x_edges, v_edges), mask=keep[:-1])
