"""Variable projection: the deadband found without guessing it (Fig. 2 joint)."""

from __future__ import annotations

import numpy as np
import pytest

from forcestate.errors import InputError
from forcestate.excitation import modulated_sine
from forcestate.fit.separable import default_shape_range, fit_separable, projected_rss
from forcestate.pipeline import identify
from forcestate.simulate import measure, simulate

DEADBAND = {"k_db": 1.0e5, "x_db": 5.0e-4, "f_f": 5.0, "b1": 5.0}
MASS = 1.0


@pytest.fixture(scope="module")
def deadband_simulation():
    excitation = modulated_sine(8.0, 150.0, 60, 800.0)
    return simulate(DEADBAND, MASS, excitation.force, excitation.sample_rate)


def _check(result, tolerance):
    values = result.model.values()
    for name in ("x_db", "k_db", "f_f"):
        np.testing.assert_allclose(
            values[name], DEADBAND[name], rtol=tolerance, atol=0.0, err_msg=name
        )


def test_clean_deadband_within_one_percent(deadband_simulation):
    result = identify(measure(deadband_simulation), mass=MASS, terms="k_db,f_f,b1")
    _check(result, 0.01)
    assert result.shape_fit is not None
    assert not result.parameters["x_db"].fixed
    assert result.parameters["x_db"].stderr > 0


def test_noisy_biased_deadband_within_five_percent(deadband_simulation):
    recording = measure(
        deadband_simulation,
        noise={"force": 0.005, "acceleration": 0.005, "displacement": 0.005},
        bias={"acceleration": 0.005},
        rng=np.random.default_rng(7),
    )
    _check(identify(recording, mass=MASS, terms="k_db,f_f,b1"), 0.05)


def test_fixed_shape_is_not_searched(deadband_simulation):
    result = identify(
        measure(deadband_simulation), mass=MASS, terms="k_db,f_f,b1", shape={"x_db": 5e-4}
    )
    assert result.shape_fit is None
    assert result.parameters["x_db"].fixed


def test_projected_rss_matches_lstsq():
    rng = np.random.default_rng(0)
    design = rng.standard_normal((200, 3)) * np.array([1e-9, 1.0, 1e3])
    target = rng.standard_normal(200)
    residual = target - design @ np.linalg.lstsq(design, target, rcond=None)[0]
    np.testing.assert_allclose(
        projected_rss(design, target), residual @ residual, rtol=1e-10, atol=0.0
    )


def test_shape_ranges_from_data():
    x = np.sin(np.linspace(0, 20, 1000))
    v = np.cos(np.linspace(0, 20, 1000))
    band = default_shape_range("x_db", x, v, 100.0)
    assert band.lower == 0.0 and band.upper < 1.0 and np.all(np.diff(band.grid) > 0)
    assert default_shape_range("p", x, v, 100.0).log_scale
    with pytest.raises(InputError):
        default_shape_range("nonsense", x, v, 100.0)


# ----------------------------------------------------------------------------- joint search
BOUC_WEN = {"k1": 5.0e4, "b1": 10.0, "boucwen": 5.0e4, "beta_gamma": 800.0, "beta_delta": -1100.0}
BOUC_WEN_TERMS = ("k1", "b1", "boucwen")
BOUC_WEN_SHAPES = ("beta_gamma", "beta_delta")


@pytest.fixture(scope="module")
def boucwen_motion():
    """A Bouc-Wen joint (M 2 kg) under a 5 Hz modulated sine: its states and the exact
    force of the registry's basis at the true shapes (noise-free, no model error)."""
    from forcestate.memory.boucwen_sim import simulate_hysteretic
    from forcestate.terms import StateData, design_matrix

    excitation = modulated_sine(5.0, 40.0, 30, 1000.0)
    sim = simulate_hysteretic(BOUC_WEN, 2.0, excitation.force, excitation.sample_rate)
    state = StateData(sim.displacement, sim.velocity, excitation.sample_rate)

    def build(shape):
        return design_matrix(BOUC_WEN_TERMS, state, shape)

    target = build(BOUC_WEN) @ np.array([BOUC_WEN[name] for name in BOUC_WEN_TERMS])
    ranges = {
        name: default_shape_range(name, sim.displacement, sim.velocity, excitation.sample_rate)
        for name in BOUC_WEN_SHAPES
    }
    return build, target, ranges, excitation, sim


def test_correlated_boucwen_shapes_are_searched_to_convergence(boucwen_motion):
    """beta_gamma and beta_delta (correlated -0.99) are found to rounding: the cyclic
    coordinate search alone stopped after 4 sweeps 68 % and 59 % off, unflagged."""
    build, target, ranges, _, _ = boucwen_motion
    fit = fit_separable(build, target, BOUC_WEN_TERMS, ranges)
    for name in BOUC_WEN_SHAPES:
        np.testing.assert_allclose(
            fit.shape[name], BOUC_WEN[name], rtol=1e-8, atol=0.0, err_msg=name
        )
    for name, value in zip(BOUC_WEN_TERMS, fit.linear.coefficients, strict=True):
        np.testing.assert_allclose(value, BOUC_WEN[name], rtol=1e-8, atol=0.0, err_msg=name)
    assert fit.converged and fit.warnings == (), fit.joint
    assert fit.to_dict()["joint_search"]["converged"] is True


def test_unconverged_shape_search_is_warned(boucwen_motion, monkeypatch):
    """A joint search cut short by its budget says so, in the fit and in identify's
    warnings; a converged one does not."""
    import forcestate.fit.separable as separable
    from forcestate.recording import Recording

    build, target, ranges, excitation, sim = boucwen_motion
    full = separable.refine_jointly
    monkeypatch.setattr(
        separable, "refine_jointly", lambda *a, **k: full(*a, **k, max_iterations=1)
    )
    fit = fit_separable(build, target, BOUC_WEN_TERMS, ranges)
    assert not fit.converged and fit.joint.iterations == 1
    assert len(fit.warnings) == 1 and fit.warnings[0].startswith("shape search not converged")
    assert fit.to_dict()["joint_search"]["converged"] is False
    recording = Recording.from_arrays(
        sample_rate=excitation.sample_rate, force=excitation.force, displacement=sim.displacement
    )
    cut = identify(recording, mass=2.0, terms="k1,b1,boucwen", uncertainty=False)
    assert any(w.startswith("shape search not converged") for w in cut.warnings), cut.warnings
    monkeypatch.setattr(separable, "refine_jointly", full)
    whole = identify(recording, mass=2.0, terms="k1,b1,boucwen", uncertainty=False)
    assert whole.shape_fit.converged, whole.shape_fit.joint
    assert not any("not converged" in w for w in whole.warnings), whole.warnings


def test_joint_refinement_walks_a_narrow_valley_and_holds_a_bound():
    """Levenberg-Marquardt on a Rosenbrock residual (valley 1e-2 wide) reaches the
    minimum from a start the coordinate search would crawl from; an optimum outside the
    range ends on the bound, converged."""
    from forcestate.fit.shape_newton import refine_jointly

    def valley(u):
        return np.array([10.0 * (u[1] - u[0] ** 2), 1.0 - u[0], 1e-3])

    found = refine_jointly(valley, np.array([0.1, 0.9]))
    assert found.converged, found
    np.testing.assert_allclose(found.position, [1.0, 1.0], rtol=0, atol=1e-6, err_msg="valley")

    def outside(u):
        return np.array([u[0] - 1.5, u[1] - 0.25, 1e-3])

    held = refine_jointly(outside, np.array([0.5, 0.5]))
    assert held.converged and held.position[0] == 1.0, held
    # converged: the free parameter within 1e-3 standard errors (sigma from the RSS 0.25)
    np.testing.assert_allclose(held.position[1], 0.25, rtol=0, atol=1e-3, err_msg="free one")
