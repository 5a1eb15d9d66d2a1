"""Scaled least squares and sample selection."""

import numpy as np
import pytest

from forcestate.errors import InputError
from forcestate.fit.linear import (
    RANK_TOLERANCE,
    breakaway_samples,
    fit_linear,
    map_design,
    numerical_rank,
    sample_mask,
)
from forcestate.forcemap import force_state_map


def test_badly_scaled_columns_are_solved_to_machine_precision():
    rng = np.random.default_rng(3)
    x = 1e-3 * rng.normal(size=2000)
    v = 5e-2 * rng.normal(size=2000)
    design = np.column_stack([x, v, x**3, x**5])
    truth = np.array([1e5, 20.0, 3e10, 1e16])
    fit = fit_linear(design, design @ truth, ["k1", "b1", "k3", "k5"])
    np.testing.assert_allclose(
        fit.coefficients,
        truth,
        rtol=1e-9,
        atol=0,
        err_msg="coefficients of columns spanning 20 decades",
    )
    assert fit.statistics.condition_number < 1e3


def test_goodness_of_fit_figures():
    design = np.column_stack([np.ones(4), np.arange(4.0)])
    target = np.array([0.0, 1.0, 2.0, 4.0])
    fit = fit_linear(design, target, ["preload", "k1"])
    residual = target - design @ np.linalg.lstsq(design, target, rcond=None)[0]
    np.testing.assert_allclose(
        fit.statistics.rms_residual,
        np.sqrt(np.mean(residual**2)),
        rtol=1e-12,
        atol=0,
        err_msg="RMS residual [N]",
    )
    r2 = 1 - np.sum(residual**2) / np.sum((target - target.mean()) ** 2)
    np.testing.assert_allclose(fit.statistics.r2, r2, rtol=1e-12, atol=0, err_msg="R^2")


def test_sign_terms_skip_near_zero_velocity_and_the_transient():
    v = np.linspace(-1.0, 1.0, 201)
    mask = sample_mask(v, ["k1", "f_f"], settle_samples=10, sign_velocity_fraction=0.05)
    assert not mask[:10].any()
    assert not mask[np.abs(v) < 0.05].any()
    assert mask[(np.abs(v) >= 0.05) & (np.arange(201) >= 10)].all()
    assert sample_mask(v, ["k1", "b1"]).all(), "no sign term: every sample is used"
    wide = sample_mask(v, ["f_f"], sign_velocity_fraction=0.01, velocity_std=0.1)
    assert not wide[np.abs(v) < 0.3].any(), "3 sigma of the velocity estimate is excluded"


def test_unidentifiable_term_is_reported():
    design = np.column_stack([np.arange(10.0), np.zeros(10)])
    with pytest.raises(InputError, match="f_f"):
        fit_linear(design, np.arange(10.0), ["k1", "f_f"])


def test_weighted_fit_equals_scipy_and_reports_its_figures():
    from scipy.linalg import lstsq

    rng = np.random.default_rng(11)
    x, v = 1e-3 * rng.normal(size=300), 5e-2 * rng.normal(size=300)
    design = np.column_stack([np.ones(300), x, v, x**3])
    target = design @ [2.0, 1e5, 20.0, 3e10] + rng.normal(size=300)
    weights = rng.uniform(0.5, 2.0, 300)
    fit = fit_linear(
        design, target, ("preload", "k1", "b1", "k3"), weights=weights, n_excluded=17, on="map"
    )
    expected = lstsq(design * weights[:, None], target * weights)[0]
    np.testing.assert_allclose(
        fit.coefficients, expected, rtol=1e-8, atol=0, err_msg="weighted least squares [SI]"
    )
    residual = target - design @ expected
    np.testing.assert_allclose(
        fit.residual, residual, rtol=0, atol=1e-9, err_msg="unweighted residual [N]"
    )
    rms = np.sqrt(np.mean(residual**2))
    np.testing.assert_allclose(
        fit.statistics.normalised_residual,
        rms / np.sqrt(np.mean(target**2)),
        rtol=1e-9,
        atol=0,
        err_msg="RMS residual / RMS target",
    )
    scale = np.sqrt(np.mean(design**2, axis=0))
    np.testing.assert_allclose(fit.scale, scale, rtol=1e-12, atol=0, err_msg="column RMS")
    np.testing.assert_allclose(
        fit.statistics.condition_number,
        np.linalg.cond(design / scale * weights[:, None]),
        rtol=1e-9,
        atol=0,
        err_msg="condition number of the scaled weighted design",
    )
    assert fit.rank == 4 and fit.statistics.n_used == 300 and fit.statistics.n_excluded == 17
    assert fit.statistics.on == "map"
    assert fit.as_dict() == dict(zip(fit.names, map(float, fit.coefficients), strict=True))
    assert list(fit.as_dict()) == ["preload", "k1", "b1", "k3"]
    stats = fit.statistics.to_dict()
    assert stats["rms_residual_unit"] == "N" and stats["n_excluded"] == 17
    assert stats["on"] == "map" and stats["r2"] == fit.statistics.r2


def test_rank_deficient_fit_and_constant_target():
    design = np.column_stack([np.arange(6.0), 2 * np.arange(6.0)])  # two equal columns
    fit = fit_linear(design, np.arange(6.0), ["k1", "k2"])
    assert fit.rank == 1 and fit.statistics.condition_number > 1e12
    constant = fit_linear(np.column_stack([np.ones(5)]), np.full(5, 3.0), ["preload"])
    assert np.isnan(constant.statistics.r2), "R^2 undefined for a constant target"
    zero = fit_linear(np.column_stack([np.ones(5)]), np.zeros(5), ["preload"])
    assert np.isnan(zero.statistics.normalised_residual)
    with pytest.raises(InputError, match="only 2 usable rows for 2 terms"):
        fit_linear(np.ones((2, 2)), np.ones(2), ["k1", "b1"])


@pytest.mark.parametrize("n_rows", [10_000, 100_000])
def test_rank_of_an_exactly_collinear_design_whatever_the_chunking(n_rows):
    """The Gram-derived singular values of [x, x, x', x^3] (summed over chunks of any size)
    and the SVD of the design give the same rank, 3 of 4: the Gram's rounding (about sqrt(eps)
    of the largest singular value) stays below the rule's 10 sqrt(eps)."""
    rng = np.random.default_rng(1)
    t = np.arange(n_rows) / 1000.0
    x = 1e-3 * np.sin(2 * np.pi * 10 * t) * np.sin(np.pi * t / t[-1])
    x = x + 1e-5 * rng.standard_normal(n_rows)
    design = np.column_stack([x, x, np.gradient(x, t), x**3])
    for chunk in (17, 1000, 4096, 7777, 30000, n_rows):
        gram = sum(block.T @ block for block in np.array_split(design, -(-n_rows // chunk)))
        scale = np.sqrt(np.diag(gram) / n_rows)
        eigen = np.linalg.eigvalsh(gram / np.outer(scale, scale))
        singular = np.sqrt(np.clip(eigen, 0.0, None))
        assert singular.min() < 0.2 * RANK_TOLERANCE * singular.max(), f"chunk {chunk}"
        assert numerical_rank(singular) == 3, f"chunk {chunk}: Gram rank"
    fit = fit_linear(design, design @ np.array([1e5, 0.0, 20.0, 3e10]), ["a", "b", "c", "d"])
    assert fit.rank == 3 and fit.statistics.condition_number == np.inf, "in memory"


def test_rank_rule_keeps_a_well_conditioned_design_and_drops_past_its_tolerance():
    assert numerical_rank(np.array([1.0, 1e-3, 1e-6])) == 3
    assert numerical_rank(np.array([1.0, 2.0 * RANK_TOLERANCE])) == 2
    assert numerical_rank(np.array([1.0, 0.5 * RANK_TOLERANCE])) == 1
    assert numerical_rank(np.array([0.0, 0.0])) == 0 and numerical_rank(np.array([])) == 0


def test_sample_mask_tail_guard_and_fraction():
    v = np.linspace(-1.0, 1.0, 21)  # 0.1 m/s steps; v[10] = 0
    tail = sample_mask(v, ["k1"], tail_samples=3)
    np.testing.assert_array_equal(tail, np.arange(21) < 18)
    # the threshold is 25 % of max |x'| over the samples kept after the transient
    mask = sample_mask(v, ["f_f"], settle_samples=5, sign_velocity_fraction=0.25)
    expected = (np.arange(21) >= 5) & (np.abs(v) >= 0.25 - 1e-12)
    np.testing.assert_array_equal(mask, expected)
    guarded = sample_mask(v, ["f_f"], sign_velocity_fraction=0.15, guard_samples=1)
    np.testing.assert_array_equal(guarded, np.abs(v) > 0.25)  # one more either side
    for fraction in (-0.1, 1.0):
        with pytest.raises(InputError, match="sign_velocity_fraction"):
            sample_mask(v, ["g"], sign_velocity_fraction=fraction)
    assert sample_mask(v, ["f_f"], sign_velocity_fraction=0.0).all()


def test_breakaway_samples_of_a_hand_made_stick_slip():
    sigma = 0.01  # velocity std [m/s]: sticking is |x'| < 0.03
    v = np.full(80, 0.5)
    v[10:25] = 0.0  # a 15-sample stick, then a slip forwards
    v[40:45] = 0.0  # too short to be a stick
    v[55:70] = 0.0
    v[70:] = -0.5  # a stick then a slip backwards
    used = np.abs(v) > 0.1
    index, direction = breakaway_samples(v, used, sigma)
    np.testing.assert_array_equal(index, [24, 69])
    np.testing.assert_array_equal(direction, [1.0, -1.0])
    assert breakaway_samples(v, used, None)[0].size == 0
    assert breakaway_samples(v, used, 0.0)[0].size == 0
    # a stick at the record's start or end is not a breakaway; nor is one without a
    # fitted sample within min_stick after it, nor a stick left through a reversal
    start = v.copy()
    start[:15] = 0.0
    assert 14 not in breakaway_samples(start, np.abs(start) > 0.1, sigma)[0]
    late = used.copy()
    late[25:40] = False
    assert 24 not in breakaway_samples(v, late, sigma)[0]
    reversal = v.copy()
    reversal[25:27] = -0.5
    reversal_used = np.abs(reversal) > 0.1
    reversal_used[25:27] = False
    assert 24 not in breakaway_samples(reversal, reversal_used, sigma)[0]
    index, _ = breakaway_samples(v, used, sigma, min_stick=16)
    assert index.size == 0


def test_map_design_is_the_cell_mean_of_every_column():
    rng = np.random.default_rng(6)
    x, v = rng.uniform(-1, 1, 500), rng.uniform(-1, 1, 500)
    columns = np.column_stack([x, v, x**3])
    target = 3 * x + rng.normal(size=500)
    fmap = force_state_map(x, v, target, bins=(4, 3), min_count=30)
    design, means, n_holes = map_design(fmap, x, v, columns, target)
    rows, targets = [], []
    for i in range(4):  # brute force, cell by cell
        for j in range(3):
            inside = (
                (x >= fmap.displacement_edges[i])
                & (x < fmap.displacement_edges[i + 1])
                & (v >= fmap.velocity_edges[j])
                & (v < fmap.velocity_edges[j + 1])
            )
            if inside.sum() >= 30:
                rows.append(columns[inside].mean(axis=0))
                targets.append(target[inside].mean())
    np.testing.assert_allclose(design, rows, rtol=1e-12, atol=1e-15, err_msg="cell means")
    np.testing.assert_allclose(means, targets, rtol=1e-12, atol=1e-12, err_msg="F_T means [N]")
    assert n_holes == 12 - len(rows) and n_holes == int(fmap.holes.sum())


def test_breakaway_boundaries():
    sigma = 0.5  # sticking is |x'| < 1.5 m/s, exactly representable
    v = np.full(40, 4.0)
    v[5:15] = 1.5  # exactly at 3 sigma: not sticking
    assert breakaway_samples(v, np.abs(v) > 2.0, sigma)[0].size == 0
    v[5:15] = 0.0  # a 10-sample stick
    used = np.abs(v) > 2.0
    late = used.copy()
    late[15:25] = False  # the first fitted sample after it is min_stick = 10 samples later
    np.testing.assert_array_equal(breakaway_samples(v, late, sigma)[0], [14])
    later = used.copy()
    later[15:26] = False  # 11 samples later: the stick does not end in that slip
    assert breakaway_samples(v, later, sigma)[0].size == 0
    only_one = np.zeros(40, dtype=bool)
    only_one[15] = True  # a single fitted sample after the stick still ends it
    index, direction = breakaway_samples(v, only_one, sigma)
    np.testing.assert_array_equal(index, [14])
    assert direction.dtype == float and direction.tolist() == [1.0]


def test_statistics_keys_small_targets_and_messages():
    rng = np.random.default_rng(12)
    x = rng.normal(size=100)
    target = 0.01 * x + 1e-4 * rng.normal(size=100)  # F_T of centinewtons: RMS below 1 N
    fit = fit_linear(x[:, None], target, ["k1"])
    residual = target - x * np.linalg.lstsq(x[:, None], target, rcond=None)[0][0]
    np.testing.assert_allclose(
        fit.statistics.normalised_residual,
        np.sqrt(np.mean(residual**2) / np.mean(target**2)),
        rtol=1e-9,
        atol=0,
        err_msg="normalised residual of a small force",
    )
    assert list(fit.statistics.to_dict()) == [
        "rms_residual",
        "rms_residual_unit",
        "r2",
        "normalised_residual",
        "n_used",
        "n_excluded",
        "condition_number",
        "on",
    ]
    with pytest.raises(InputError) as error:
        sample_mask(np.ones(5), ["f_f"], sign_velocity_fraction=2.0)
    assert str(error.value) == "sign_velocity_fraction must be in [0, 1)"
    index, direction = breakaway_samples(np.zeros(5), np.ones(5, bool), None)
    assert index.dtype.kind == "i" and direction.dtype == float


def test_map_design_with_empty_cells_at_the_grid_end():
    x = np.concatenate([np.full(10, 0.1), np.full(10, 0.4)])
    v = np.concatenate([np.full(10, 0.1), np.full(10, 0.1)])
    fmap = force_state_map(
        x, v, x, edges=(np.array([0.0, 0.25, 0.5, 0.75, 1.0]), np.array([0.0, 0.5, 1.0]))
    )
    design, means, n_holes = map_design(fmap, x, v, np.column_stack([x]), x)
    np.testing.assert_allclose(design[:, 0], [0.1, 0.4], rtol=1e-12, atol=0, err_msg="x [m]")
    np.testing.assert_allclose(means, [0.1, 0.4], rtol=1e-12, atol=0, err_msg="F_T [N]")
    assert n_holes == 6


def test_r2_of_a_small_target_is_the_closed_form():
    # a target of millinewtons: its total sum of squares is far below 1 N^2
    rng = np.random.default_rng(11)
    x = rng.uniform(-1, 1, 200)
    target = 1e-3 * (2 * x + 0.1 * rng.normal(size=200))
    fit = fit_linear(x[:, None], target, ["k1"])
    residual = target - x * (x @ target / (x @ x))  # one-column least squares
    ss_tot = np.sum((target - target.mean()) ** 2)
    assert ss_tot < 1.0
    np.testing.assert_allclose(
        fit.statistics.r2, 1 - np.sum(residual**2) / ss_tot, rtol=1e-12, atol=0, err_msg="R^2"
    )


def test_breakaway_after_a_skipped_stick_is_still_found():
    sigma = 0.01
    v = np.full(80, 0.5)
    v[10:25] = 0.0
    v[40:45] = 0.0
    v[55:70] = 0.0
    v[70:] = -0.5
    used = np.abs(v) > 0.1
    late = used.copy()
    late[25:40] = False  # the first stick has no fitted sample within min_stick after it
    index, direction = breakaway_samples(v, late, sigma)
    np.testing.assert_array_equal(index, [69])
    np.testing.assert_array_equal(direction, [-1.0])
