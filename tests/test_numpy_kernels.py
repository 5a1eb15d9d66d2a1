"""The numpy passes that replaced numba kernels agree with those kernels (tests/numba_references).

Integer results (counts, indices, flags, first positions) must be equal; sums agree to
rtol 1e-12 (Gram entries to 1e-12 of sqrt(G_ii G_jj), their Cauchy-Schwarz scale, since
X^T r0 of a near solution cancels); the five-tap filter is bitwise the same.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import numba_references as reference
from forcestate.fit import gram
from forcestate.fit.restore_kernel import five_taps
from forcestate.fit.uncertainty import batch_bounds
from forcestate.io import validate_kernels as kernels
from forcestate.map_kernels import BLOCK, cell_sums, cells, masked_range, masked_squares

SUM_RTOL = 1e-12
BOUNDARY = kernels.BLOCK  # a block boundary of the record checks' passes
LENGTHS = (1, 2, 3, BOUNDARY - 1, BOUNDARY, BOUNDARY + 1, 3 * BOUNDARY + 17)


def _times(n, rng, jitter=1e-4):
    return np.arange(n) / 1000.0 + jitter * 1e-3 * rng.standard_normal(n)


def _same_steps(time, median):
    new, old = kernels.time_steps(time, median), reference.time_steps(time, median)
    assert new[:3] == tuple(old[:3]), f"first bad, gaps, first gap {new[:3]} vs {old[:3]}"
    np.testing.assert_equal(new[3], old[3], err_msg="gap length [steps]")
    np.testing.assert_allclose(new[4:], old[4:], rtol=SUM_RTOL, atol=0, err_msg="sums [s]")


@pytest.mark.parametrize("n", LENGTHS)
def test_time_steps_equal_the_loop_on_clean_gapped_and_broken_times(n):
    rng = np.random.default_rng(n)
    time = _times(n, rng)
    _same_steps(time, 1e-3)
    for where in {1, n // 2, n - 1, min(BOUNDARY, n - 1), min(BOUNDARY + 1, n - 1)}:
        if where < 1 or where >= n:
            continue
        gapped = time.copy()
        gapped[where:] += 2e-3  # a missing sample (two, three steps) at ``where``
        if where + 3 < n:
            gapped[where + 3 :] += 1e-3
        _same_steps(gapped, 1e-3)
        broken = gapped.copy()
        broken[where] = broken[where - 1]  # not increasing at ``where``
        _same_steps(broken, 1e-3)
        broken[where] = np.nan
        _same_steps(broken, 1e-3)


@pytest.mark.parametrize("median", [-1e-3, np.nan, np.inf, 5e-324, 1e-310])
def test_time_steps_without_a_normal_median_test_every_step_as_the_loop(median):
    rng = np.random.default_rng(7)
    time = _times(3 * BOUNDARY + 5, rng)
    time[BOUNDARY + 2 :] += 2e-3  # a gap of three steps
    _same_steps(time, median)


def test_time_steps_count_steps_just_over_one_and_a_half_medians_as_the_loop():
    """Steps at the edge of the 1.4-median screen and of the 1.5 ratio: same gaps."""
    median = 1e-3
    edges = np.array([1.4, np.nextafter(1.4, 2), 1.5, np.nextafter(1.5, 2), 1.76, 2.0, 2.26])
    steps = np.full(3 * BOUNDARY, median)
    steps[5 : 5 + edges.size] = edges * median
    steps[BOUNDARY - 3 : BOUNDARY - 3 + edges.size] = edges * median  # across a block end
    _same_steps(np.concatenate([[0.0], np.cumsum(steps)]), median)


@pytest.mark.parametrize("n", LENGTHS)
def test_worst_deviation_is_the_loops_value_and_first_sample(n):
    rng = np.random.default_rng(n + 1)
    time = _times(n, rng, jitter=0.1)
    assert kernels.worst_deviation(time, 1e-3, 0.0) == reference.worst_deviation(time, 1e-3, 0.0)
    tied = np.round(time * 1e3) / 1e3  # on the grid: many ties at one value
    tied[n // 2 :: 7] += 1e-4
    assert kernels.worst_deviation(tied, 1e-3, 0.0) == reference.worst_deviation(tied, 1e-3, 0.0)
    tied[n // 3] = np.nan
    assert kernels.worst_deviation(tied, 1e-3, 0.0) == reference.worst_deviation(tied, 1e-3, 0.0)


@pytest.mark.parametrize("n", LENGTHS)
def test_rail_samples_equal_the_loop_with_runs_across_block_ends(n):
    rng = np.random.default_rng(n + 2)
    values = rng.uniform(-1.0, 1.0, n)
    pairs = [(-0.999, 0.999), (-0.5, 0.5), (-2.0, 2.0)]
    for low, high in pairs:
        assert kernels.rail_samples(values, low, high) == reference.rail_samples(values, low, high)
    railed = values.copy()
    railed[(np.arange(n) % 97) == 0] = 1.0  # isolated rail samples: no run
    assert kernels.rail_samples(railed, -1.0, 1.0) == reference.rail_samples(railed, -1.0, 1.0)
    if n > BOUNDARY:
        railed[BOUNDARY - 1 : BOUNDARY + 1] = -1.0  # a run split by the block boundary
        railed[5] = np.nan
        got = kernels.rail_samples(railed, -1.0, 1.0)
        assert got == reference.rail_samples(railed, -1.0, 1.0)
        assert got[1] >= 2, "the run over the boundary counts"


@pytest.mark.parametrize("n", LENGTHS)
def test_centred_squares_and_sign_changes_equal_the_loops(n):
    rng = np.random.default_rng(n + 3)
    values = np.sin(np.arange(n) * 0.01) + 0.3 * rng.standard_normal(n) + 5.0
    mean = float(np.mean(values))
    np.testing.assert_allclose(
        kernels.centred_squares(values, mean),
        reference.centred_squares(values, mean),
        rtol=SUM_RTOL,
        atol=0,
        err_msg="sum of centred squares",
    )
    for level in (0.0, 0.1, 0.5, 10.0):
        got = kernels.sign_changes(values, mean, level)
        assert got == reference.sign_changes(values, mean, level), f"level {level}"
    values[:: max(n // 5, 1)] = np.nan
    assert kernels.sign_changes(values, mean, 0.1) == reference.sign_changes(values, mean, 0.1)


def _grid(n_x, n_v, even):
    x_edges, v_edges = np.linspace(-1.0, 1.0, n_x + 1), np.linspace(-3.0, 3.0, n_v + 1)
    if not even:
        x_edges = np.sort(np.r_[x_edges[:-1] + 0.01 * np.arange(n_x), 1.0])
    return x_edges, even, v_edges, True


def _samples(n, rng, x_edges, v_edges):
    x, v = rng.uniform(-1.2, 1.2, n), rng.uniform(-3.5, 3.5, n)
    x[:: max(n // 40, 1)] = rng.choice(x_edges, x[:: max(n // 40, 1)].size)  # on edges
    v[1 :: max(n // 40, 1)] = rng.choice(v_edges, v[1 :: max(n // 40, 1)].size)
    return x, v


@pytest.mark.parametrize("even", [True, False])
@pytest.mark.parametrize("n", [1, 2, BLOCK - 1, BLOCK + 1, 2 * BLOCK + 5])
def test_cells_equal_the_loop_and_the_search(n, even):
    rng = np.random.default_rng(n)
    grid = _grid(25, 21, even)
    x, v = _samples(n, rng, grid[0], grid[2])
    got, old = np.empty(n, np.int64), np.empty(n, np.int64)
    cells(x, v, *grid, got)
    reference.cells(x, v, *grid, old)
    np.testing.assert_array_equal(got, old, err_msg="flat cells vs the numba loop")
    ix = np.searchsorted(grid[0], x, side="right") - 1
    iv = np.searchsorted(grid[2], v, side="right") - 1
    inside = (ix >= 0) & (ix < 25) & (iv >= 0) & (iv < 21)
    np.testing.assert_array_equal(got, np.where(inside, ix * 21 + iv, -1), err_msg="vs search")


@pytest.mark.parametrize(
    "edges, arithmetic",
    [
        (np.linspace(100.0, 100.01, 26), True),  # far from zero: rounding of |e_0|
        (np.linspace(-1.0, 1.0, 26) + 8e-12 * np.linspace(0, 1, 26) ** 2, True),  # near even
        (np.linspace(-1e-300, 1e-300, 4), True),  # tiny widths
        (np.linspace(-1e-309, 1e-309, 3), False),  # subnormal: the scale overflows
        (np.linspace(0.0, 1.0, 2), True),
    ],
)
def test_values_on_and_beside_edges_land_where_the_search_puts_them(edges, arithmetic):
    from forcestate.forcemap import _even
    from forcestate.map_kernels import _arithmetic

    even = _even(edges)
    assert (_arithmetic(edges, even) is not None) == arithmetic, "the path taken"
    values = np.concatenate(
        [edges, np.nextafter(edges, np.inf), np.nextafter(edges, -np.inf), edges[:-1] / 2]
    )
    v_edges = np.array([-1.0, 1.0])
    got, old = np.empty(values.size, np.int64), np.empty(values.size, np.int64)
    cells(values, np.zeros(values.size), edges, even, v_edges, True, got)
    if arithmetic:
        reference.cells(values, np.zeros(values.size), edges, even, v_edges, True, old)
        np.testing.assert_array_equal(got, old, err_msg="cells vs the numba loop")
    ix = np.searchsorted(edges, values, side="right") - 1
    want = np.where((ix >= 0) & (ix < edges.size - 1), ix, -1)
    np.testing.assert_array_equal(got, want, err_msg="cells vs searchsorted")


def test_nan_and_huge_samples_fall_outside_the_grid():
    grid = _grid(4, 3, True)
    x = np.array([np.nan, 0.0, 1e300, -1e300, 0.0, np.inf])
    v = np.array([0.0, np.nan, 0.0, 0.0, -np.inf, 0.0])
    got = np.empty(x.size, np.int64)
    cells(x, v, *grid, got)
    np.testing.assert_array_equal(got, -np.ones(x.size, np.int64), err_msg="outside: -1")


@pytest.mark.parametrize("masked", [False, True])
@pytest.mark.parametrize("n", [1, BLOCK + 1, 3 * BLOCK + 7])
def test_cell_sums_range_and_squares_equal_the_loops(n, masked):
    rng = np.random.default_rng(n + masked)
    grid = _grid(25, 25, True)
    x, v = _samples(n, rng, grid[0], grid[2])
    v = np.minimum(v, 2.0)  # the cells of v above 2.04 m/s stay empty
    force = 100.0 * rng.standard_normal(n) + 20.0
    mask = rng.random(n) < 0.7 if masked else np.zeros(0, bool)
    if masked:
        mask[BLOCK : 2 * BLOCK] = False  # a block with no sample: its cells stay empty
    new = np.zeros(625, np.int64), np.zeros(625), np.zeros(625)
    old = np.zeros(625, np.int64), np.zeros(625), np.zeros(625)
    cell_sums(x, v, force, mask, *grid, *new)
    reference.cell_sums(x, v, force, mask, *grid, *old)
    np.testing.assert_array_equal(new[0], old[0], err_msg="cell counts")
    assert (new[0] == 0).any(), "some cells are empty"
    np.testing.assert_allclose(new[1], old[1], rtol=SUM_RTOL, atol=1e-9, err_msg="sum F_T [N]")
    np.testing.assert_allclose(new[2], old[2], rtol=SUM_RTOL, atol=0, err_msg="sum F_T^2 [N^2]")
    assert masked_range(x, v, mask) == reference.masked_range(x, v, mask), "ranges, count"
    keep = mask if masked else np.ones(n, bool)
    got, want = masked_squares(force, keep), reference.masked_squares(force, keep)
    assert got[1] == want[1], "masked count"
    np.testing.assert_allclose(got[0], want[0], rtol=SUM_RTOL, atol=0, err_msg="sum F^2 [N^2]")


def test_an_empty_selection_has_the_loops_empty_range_and_squares():
    x = np.arange(5.0)
    none = np.zeros(5, bool)
    assert masked_range(x, x, none) == reference.masked_range(x, x, none)
    assert masked_range(x[:0], x[:0], np.zeros(0, bool)) == (np.inf, -np.inf, np.inf, -np.inf, 0)
    assert masked_squares(x, none) == reference.masked_squares(x, none) == (0.0, 0)


def _old_pass(columns, target, used, extra, start, mean, bounds, size):
    """fit.gram._pass as it was, with the numba _accumulate (reference)."""
    n_terms = start.size
    width = n_terms + 2 + (extra is not None)
    grams = np.zeros((bounds.size - 1, width, width))
    total = 0.0
    for lo in range(0, used.size, size):
        hi = min(lo + size, used.size)
        total += reference._accumulate(
            np.ascontiguousarray(columns(lo, hi), dtype=float),
            target[lo:hi],
            np.zeros(0) if extra is None else extra[lo:hi],
            used[lo:hi],
            start,
            float(mean),
            lo,
            bounds,
            grams,
        )
    upper = np.triu(np.ones((width, width), dtype=bool), 1)
    grams.transpose(0, 2, 1)[:, upper] = grams[:, upper]
    return grams, total


@pytest.mark.parametrize("with_extra", [False, True])
@pytest.mark.parametrize("n, size", [(50, 7), (200_000, gram.CHUNK), (70_001, 1000)])
def test_gram_pass_equals_the_compiled_one(n, size, with_extra):
    rng = np.random.default_rng(n)
    x = rng.standard_normal(n)
    design = np.column_stack([x, 0.1 * x**3, np.sign(x), np.ones(n)])
    target = design @ [2.0, -1.0, 0.3, 0.5] + 0.01 * rng.standard_normal(n)
    used = rng.random(n) < 0.9
    used[: min(n, 3 * size)] = False  # chunks with no used row
    extra = rng.standard_normal(n) if with_extra else None
    start, mean = np.array([1.9, -1.1, 0.25, 0.45]), 0.3
    bounds = batch_bounds(n, int(used.sum()))
    args = (lambda lo, hi: design[lo:hi], target, used, extra, start, mean, bounds, size)
    grams, total = gram._pass(*args)
    old_grams, old_total = _old_pass(*args)
    scale = np.sqrt(np.einsum("bii,bjj->bij", old_grams, old_grams))
    np.testing.assert_array_less(
        np.abs(grams - old_grams), SUM_RTOL * scale + 1e-300, err_msg="per-batch Gram"
    )
    np.testing.assert_array_equal(grams, grams.transpose(0, 2, 1), err_msg="symmetric")
    spread = np.sqrt(old_grams[:, 5, 5].sum() * used.sum())
    np.testing.assert_allclose(total, old_total, rtol=0, atol=SUM_RTOL * spread, err_msg="sum")


def test_gram_pass_ignores_non_finite_values_on_unused_rows():
    """The unused rows are zeroed in the block, not multiplied by 0: NaN/inf there add
    nothing, and the Gram matrices and the sum are those of finite values there."""
    n, size = 70_001, 1000
    rng = np.random.default_rng(3)
    x = rng.standard_normal(n)
    design = np.column_stack([x, 0.1 * x**3, np.sign(x), np.ones(n)])
    target = design @ [2.0, -1.0, 0.3, 0.5] + 0.01 * rng.standard_normal(n)
    extra = rng.standard_normal(n)
    used = rng.random(n) < 0.9
    start, mean = np.array([1.9, -1.1, 0.25, 0.45]), 0.3
    bounds = batch_bounds(n, int(used.sum()))
    clean = gram._pass(lambda lo, hi: design[lo:hi], target, used, extra, start, mean, bounds, size)
    dirty_design, dirty_target, dirty_extra = design.copy(), target.copy(), extra.copy()
    dirty_design[~used, 1] = np.inf
    dirty_target[~used] = np.nan
    dirty_extra[~used] = -np.inf
    dirty = gram._pass(
        lambda lo, hi: dirty_design[lo:hi],
        dirty_target,
        used,
        dirty_extra,
        start,
        mean,
        bounds,
        size,
    )
    np.testing.assert_array_equal(dirty[0], clean[0], err_msg="per-batch Gram")
    np.testing.assert_equal(dirty[1], clean[1], err_msg="sum of y - mean [N]")


@pytest.mark.parametrize("n", [1, 2, 3, 4, BLOCK - 1, BLOCK, BLOCK + 1, 2 * BLOCK + 3])
def test_five_taps_is_bitwise_the_loop_also_in_place(n):
    rng = np.random.default_rng(n)
    values, taps = rng.standard_normal(n), rng.standard_normal(5)
    before, after = rng.standard_normal(2), rng.standard_normal(2)
    old, new = np.empty(n), np.empty(n)
    reference.five_taps(values, taps, before, after, old)
    five_taps(values, taps, before, after, new)
    np.testing.assert_array_equal(new, old, err_msg="five taps")
    five_taps(values, taps, before, after, values)
    np.testing.assert_array_equal(values, old, err_msg="five taps in place")


finite = st.floats(-1e6, 1e6, allow_nan=False, width=64)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.one_of(finite, st.sampled_from([0.0, 1.0, -1.0, np.nan])), min_size=1, max_size=80),
    st.integers(1, 9),
    st.booleans(),
)
def test_property_passes_equal_the_loops_on_any_values(values, bins, even):
    values = np.asarray(values)
    known = values[np.isfinite(values)]
    mean, level = (float(np.mean(known)), 0.1 * float(np.std(known))) if known.size else (0, 0)
    assert kernels.sign_changes(values, mean, level) == reference.sign_changes(values, mean, level)
    assert kernels.rail_samples(values, -1.0, 1.0) == reference.rail_samples(values, -1.0, 1.0)
    edges = np.linspace(-2.0, 2.0, bins + 1) * (1.0 if even else np.linspace(1, 2, bins + 1))
    edges = np.sort(edges)
    swapped = values[::-1].copy()
    got, old = np.empty(values.size, np.int64), np.empty(values.size, np.int64)
    finite_values = np.nan_to_num(values, nan=0.5)  # the loop's NaN bin is undefined
    cells(finite_values, swapped * 0 + 0.1, edges, even, edges, True, got)
    reference.cells(finite_values, swapped * 0 + 0.1, edges, even, edges, True, old)
    np.testing.assert_array_equal(got, old, err_msg="cells")


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.sampled_from([1.0, 1.0, 1.0, 1.001, 2.0, 3.0, 2.6, 0.0, -1.0]), max_size=60),
    st.floats(0.0, 1e3, allow_nan=False),
)
def test_property_time_passes_equal_the_loops_on_any_steps(steps, start):
    time = start + np.cumsum(np.r_[0.0, steps]) * 1e-3
    _same_steps(time, 1e-3)
    line = kernels.worst_deviation(time, 1e-3, start)
    assert line == reference.worst_deviation(time, 1e-3, start), "worst deviation, sample"
    np.testing.assert_allclose(
        kernels.centred_squares(time, start),
        reference.centred_squares(time, start),
        rtol=SUM_RTOL,
        atol=0,
        err_msg="centred squares [s^2]",
    )


def test_a_time_column_of_mostly_repeated_times_is_refused_as_not_increasing():
    # median step 0: the numba loop divided by it (ZeroDivisionError); the pass does not
    from forcestate.errors import InputError
    from forcestate.io.validate import time_base

    with pytest.raises(InputError) as error:
        time_base(np.array([0.0, 1.0, 1.0, 1.0, 1.0]), source="f.csv")
    assert str(error.value) == (
        "f.csv: channel 'time': time is not increasing at sample 2 (1 s then 1 s)"
    )
