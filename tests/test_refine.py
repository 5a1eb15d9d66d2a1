"""Simulation-error refinement: recovers a perturbed model, guards against instability."""

from __future__ import annotations

import numpy as np
import pytest

from forcestate.errors import InputError
from forcestate.model import IdentifiedModel, Parameter
from forcestate.refine import refine_simulation
from forcestate.simulate import simulate

TRUE = {"k1": 4.0e3, "b1": 3.0, "k3": 2.0e8}
MASS = 1.2
FS = 500.0


def _record(seed=3, n=3000):
    rng = np.random.default_rng(seed)
    time = np.arange(n) / FS
    force = sum(
        rng.uniform(0.5, 1.0) * np.sin(2 * np.pi * f * time + rng.uniform(0, 2 * np.pi))
        for f in (3.0, 7.0, 9.5, 11.0, 17.0)
    )
    sim = simulate(TRUE, MASS, force, FS, interpolation="bandlimited")
    return force, sim.displacement


def _model(values, mass, fixed_mass=False):
    parameters = {n: Parameter(n, float(v), "") for n, v in values.items()}
    return IdentifiedModel(
        Parameter("mass", mass, "kg", fixed=fixed_mass), parameters, tuple(values)
    )


def test_refinement_recovers_a_perturbed_model():
    force, displacement = _record()
    start = _model({"k1": 3.8e3, "b1": 3.6, "k3": 1.6e8}, 1.25)
    result = refine_simulation(start, force, displacement, FS, skip_samples=0)
    assert result.improved
    assert result.rms_refined < 1e-3 * result.rms_start
    refined = result.model.values()
    for name, value in TRUE.items():
        np.testing.assert_allclose(
            refined[name], value, rtol=1e-4, atol=0, err_msg=f"{name} not recovered"
        )
    np.testing.assert_allclose(
        result.model.mass.value, MASS, rtol=1e-4, atol=0, err_msg="mass not recovered"
    )
    as_dict = result.to_dict()
    assert as_dict["equation_error"]["parameters"]["k1"]["value"] == 3.8e3
    assert "simulation error" in result.summary()


def test_fixed_mass_stays_fixed():
    force, displacement = _record()
    start = _model({"k1": 3.9e3, "b1": 3.3, "k3": 1.9e8}, MASS, fixed_mass=True)
    result = refine_simulation(start, force, displacement, FS)
    assert "mass" not in result.names
    assert result.model.mass.value == MASS


def test_unstable_start_is_guarded():
    force, displacement = _record(n=1500)
    start = _model({"k1": -2.0e3, "b1": 3.0, "k3": -2.0e8}, MASS)  # diverges
    result = refine_simulation(start, force, displacement, FS, max_evaluations=10)
    # closed form: M s^2 + b1 s + k1 with k1 < 0 has a real root > 0, so the free run of
    # the start grows without bound and its error is reported as infinite
    assert np.max(np.roots([MASS, 3.0, -2.0e3]).real) > 0
    assert result.rms_start == np.inf
    # 10 evaluations do not find a stable model here: the start is returned unchanged,
    # and not reported as an improvement
    assert not result.improved
    assert result.rms_refined == np.inf
    assert result.model.values() == start.values()
    assert "refinement not kept" in result.summary()


def test_bad_input_raises():
    force, displacement = _record(n=500)
    start = _model(TRUE, MASS)
    with pytest.raises(InputError):
        refine_simulation(start, force, displacement[:-1], FS)
    with pytest.raises(InputError, match="bound_factor"):
        refine_simulation(start, force, displacement, FS, bound_factor=1.0)
    with pytest.raises(InputError, match="zero"):
        refine_simulation(start, force, 0 * displacement, FS)


def test_refinement_converges_for_tiny_displacements():
    # the stopping rules must not depend on the units of x: a 1e-7 m response
    rng = np.random.default_rng(5)
    time = np.arange(3000) / FS
    force = 1e-4 * sum(
        np.sin(2 * np.pi * f * time + rng.uniform(0, 2 * np.pi)) for f in (3.0, 7.0, 11.0, 17.0)
    )
    true = {"k1": 4.0e3, "b1": 3.0}
    displacement = simulate(true, MASS, force, FS, interpolation="bandlimited").displacement
    assert np.max(np.abs(displacement)) < 1e-6
    start = _model({"k1": 3.6e3, "b1": 3.5}, 1.3)
    result = refine_simulation(start, force, displacement, FS, skip_samples=0)
    values = result.model.values()
    for name, value in true.items():
        np.testing.assert_allclose(
            values[name], value, rtol=1e-3, atol=0, err_msg=f"{name} not recovered"
        )
    np.testing.assert_allclose(
        result.model.mass.value, MASS, rtol=1e-3, atol=0, err_msg="mass not recovered"
    )
