"""The linear fit from per-chunk statistics against a plain lstsq of the whole design."""

import numpy as np
import pytest

from forcestate.errors import InputError
from forcestate.fit.gram import fit_in_chunks
from forcestate.fit.uncertainty import batch_means_uncertainty, mass_sensitivity

N = 100_000


def _problem(seed=0, collinear=0.0):
    rng = np.random.default_rng(seed)
    t = np.arange(N) / 1000.0
    x = 1e-3 * np.sin(2 * np.pi * 7 * t) * (1 + 0.3 * np.sin(0.5 * t))
    v = np.gradient(x, t) + collinear * 0
    columns = np.column_stack([x, v, x**3, np.sign(v), x + collinear * rng.standard_normal(N)])
    if not collinear:
        columns = columns[:, :4]
    truth = np.array([1e5, 20.0, 3e10, 5.0, 1e3][: columns.shape[1]])
    noise = np.convolve(rng.standard_normal(N), np.ones(30) / 30, mode="same")  # correlated
    target = columns @ truth + 0.5 * noise
    used = np.abs(v) > 0.05 * np.abs(v).max()
    used[:500] = False
    acceleration = np.gradient(v, t)
    return columns, target, used, acceleration


def _plain_lstsq(columns, target, used):
    design = columns[used]
    scale = np.sqrt(np.mean(design**2, axis=0))
    solution, _, rank, singular = np.linalg.lstsq(design / scale, target[used], rcond=None)
    return solution / scale, rank, singular[0] / singular[-1]


def test_coefficients_statistics_and_intervals_equal_those_of_the_whole_design():
    columns, target, used, acceleration = _problem()
    names = ("k1", "b1", "k3", "f_f")
    fit = fit_in_chunks(
        lambda lo, hi: columns[lo:hi],
        target,
        used,
        names,
        n_excluded=int((~used).sum()),
        acceleration=acceleration,
        chunk_size=7_777,
    )
    coefficients, rank, condition = _plain_lstsq(columns, target, used)
    assert fit.solver == "gram" and fit.rank == rank == 4
    np.testing.assert_allclose(
        fit.coefficients, coefficients, rtol=1e-10, err_msg="coefficients [SI] vs lstsq"
    )
    np.testing.assert_allclose(
        fit.statistics.condition_number, condition, rtol=1e-8, err_msg="condition number [-]"
    )
    residual = target[used] - columns[used] @ coefficients
    np.testing.assert_allclose(
        fit.statistics.rms_residual,
        np.sqrt(np.mean(residual**2)),
        rtol=1e-9,
        err_msg="RMS residual [N]",
    )
    y = target[used]
    r2 = 1 - np.sum(residual**2) / np.sum((y - y.mean()) ** 2)
    np.testing.assert_allclose(fit.statistics.r2, r2, rtol=1e-12, err_msg="R^2 [-]")
    whole = batch_means_uncertainty(
        columns[used],
        residual,
        coefficients,
        names,
        sample_index=np.flatnonzero(used),
        n_total=N,
    )
    np.testing.assert_allclose(
        fit.uncertainty.stderr, whole.stderr, rtol=1e-8, err_msg="batch-means stderr [SI]"
    )
    np.testing.assert_allclose(
        fit.mass_sensitivity,
        mass_sensitivity(columns[used], acceleration[used]),
        rtol=1e-8,
        err_msg="d(coefficients)/dM [SI/kg]",
    )


def test_any_chunk_size_gives_the_same_fit():
    columns, target, used, _ = _problem(seed=1)
    fits = [
        fit_in_chunks(
            lambda lo, hi: columns[lo:hi],
            target,
            used,
            ("a", "b", "c", "d"),
            n_excluded=0,
            chunk_size=size,
        )
        for size in (1_000, 65_536, N)
    ]
    for other in fits[1:]:
        np.testing.assert_allclose(
            other.coefficients, fits[0].coefficients, rtol=1e-9, err_msg="coefficients [SI]"
        )
        np.testing.assert_allclose(
            other.uncertainty.stderr, fits[0].uncertainty.stderr, rtol=1e-9, err_msg="stderr"
        )


def test_an_ill_conditioned_design_is_solved_by_tsqr_like_lstsq():
    columns, target, used, _ = _problem(seed=2, collinear=1e-9)  # column 5 ~ column 1
    fit = fit_in_chunks(lambda lo, hi: columns[lo:hi], target, used, tuple("abcde"), n_excluded=0)
    coefficients, rank, condition = _plain_lstsq(columns, target, used)
    assert fit.solver == "tsqr", fit.statistics.condition_number
    assert fit.rank == rank
    np.testing.assert_allclose(
        fit.statistics.condition_number, condition, rtol=1e-6, err_msg="condition number [-]"
    )
    model = columns[used] @ fit.coefficients
    np.testing.assert_allclose(
        model,
        columns[used] @ coefficients,
        rtol=0,
        atol=1e-9 * np.abs(target).max(),
        err_msg="fitted force [N] of the ill-conditioned design vs lstsq",
    )


def test_a_column_that_is_zero_on_the_fitted_samples_is_refused():
    columns, target, used, _ = _problem()
    columns = columns.copy()
    columns[used, 2] = 0.0
    with pytest.raises(InputError, match="k3"):
        fit_in_chunks(
            lambda lo, hi: columns[lo:hi], target, used, ("k1", "b1", "k3", "f_f"), n_excluded=0
        )


def test_identify_defaults_equal_a_plain_lstsq_on_its_own_states():
    """The default path (fixed terms, batch means) fits in chunks: its coefficients are the
    column-scaled lstsq of the whole design built from the states it reports."""
    from forcestate.excitation import modulated_sine
    from forcestate.pipeline import identify
    from forcestate.simulate import measure, simulate

    excitation = modulated_sine(10.0, 100.0, 80, 2000.0)
    truth = {"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10, "f_f": 2.0}
    sim = simulate(truth, 0.9, excitation.force, excitation.sample_rate)
    rec = measure(
        sim,
        noise={"force": 0.01, "displacement": 0.01, "acceleration": 0.01},
        rng=np.random.default_rng(4),
    )
    result = identify(rec, mass=0.9, terms="k1,b1,k3,f_f")
    x, v = result.states.displacement, result.states.velocity
    design = np.column_stack([x, v, x**3, np.sign(v)])
    coefficients, _, _ = _plain_lstsq(design, result.transmitted_force, result.used)
    np.testing.assert_allclose(
        [result.parameters[k].value for k in truth],
        coefficients,
        rtol=1e-9,
        err_msg="identify's coefficients [SI] vs lstsq on its states",
    )


def test_a_noise_free_fit_and_a_far_pilot_still_equal_lstsq():
    """The single pass expands about a pilot fit on a few spans: on an exact model (the
    residual at rounding level) and on a record whose early spans mislead the pilot (a
    column that is zero there), the result is still the whole design's lstsq."""
    columns, _, used, _ = _problem(seed=5)
    truth = np.array([1e5, 20.0, 3e10, 5.0])
    exact = columns @ truth
    fit = fit_in_chunks(lambda lo, hi: columns[lo:hi], exact, used, tuple("abcd"), n_excluded=0)
    np.testing.assert_allclose(fit.coefficients, truth, rtol=1e-9, err_msg="noise-free [SI]")
    assert fit.statistics.rms_residual <= 1e-9 * np.sqrt(np.mean(exact[used] ** 2))
    skewed = columns.copy()
    skewed[: N // 2, 1] = 0.0  # b1's column absent from the first half
    rng = np.random.default_rng(6)
    target = skewed @ truth + rng.standard_normal(N)
    fit = fit_in_chunks(lambda lo, hi: skewed[lo:hi], target, used, tuple("abcd"), n_excluded=0)
    coefficients, _, _ = _plain_lstsq(skewed, target, used)
    np.testing.assert_allclose(
        fit.coefficients, coefficients, rtol=1e-10, err_msg="coefficients [SI] vs lstsq"
    )
    residual = target[used] - skewed[used] @ coefficients
    np.testing.assert_allclose(
        fit.statistics.rms_residual,
        np.sqrt(np.mean(residual**2)),
        rtol=1e-10,
        err_msg="RMS residual [N]",
    )
