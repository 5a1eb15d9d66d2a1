"""Transmitted force and the force-state map."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from forcestate.forcemap import force_state_map, grid_edges, transmitted_force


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
    assert int(whole.count.sum()) == 200, "every sample falls in the grid spanning the data"
