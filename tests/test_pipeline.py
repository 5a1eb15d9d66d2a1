"""The pipeline end to end: exact recovery and a noisy holdout-style check."""

import numpy as np
import pytest

from forcestate.errors import InputError
from forcestate.excitation import modulated_sine
from forcestate.pipeline import identify
from forcestate.simulate import simulate
from forcestate.studies.table1 import HOLDOUT_JOINT, holdout_study

EXACT_CASES = {
    "cubic": {"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10},
    "friction": {"preload": 2.0, "k1": 1.0e5, "b1": 20.0, "f_f": 5.0, "g": 2.0e3},
    "powers": {"k1": 1.0e5, "k2": 4.0e7, "b1": 10.0, "b3": 3.0e3, "k5": 1.0e16},
    "deadband": {"k_db": 2.0e5, "b_db": 15.0, "f_f": 3.0, "b1": 2.0},
}


@pytest.mark.parametrize("case", EXACT_CASES)
def test_true_states_recover_parameters_to_1e8(case):
    truth = EXACT_CASES[case]
    shape = {"x_db": 2e-4} if "k_db" in truth else {}
    ex = modulated_sine(10.0, 100.0, 30, 2000.0)
    sim = simulate({**truth, **shape}, 0.9, ex.force, ex.sample_rate)
    rec = sim.to_recording(("force", "displacement", "velocity", "acceleration"))
    result = identify(rec, mass=0.9, terms=tuple(truth), shape=shape, estimator="none")
    values = result.model.values()
    for name, value in truth.items():
        np.testing.assert_allclose(
            values[name],
            value,
            rtol=1e-8,
            atol=0,
            err_msg=f"{case}: {name} [{result.parameters[name].unit}]",
        )


def test_fit_on_map_cells_recovers_a_linear_joint():
    ex = modulated_sine(10.0, 100.0, 60, 1000.0)
    sim = simulate({"k1": 1e5, "b1": 30.0}, 0.9, ex.force, ex.sample_rate)
    result = identify(sim.to_recording(), mass=0.9, terms="k1,b1", fit_on="map")
    assert result.fit.on == "map"
    values = result.model.values()
    np.testing.assert_allclose(values["k1"], 1e5, rtol=1e-4, atol=0, err_msg="k1 [N/m]")
    np.testing.assert_allclose(values["b1"], 30.0, rtol=1e-2, atol=0, err_msg="b1 [N s/m]")
    assert result.force_map.holes.any(), "the spiral leaves holes in the corners"


@pytest.mark.parametrize("seed", [1, 2])
def test_noisy_friction_joint_within_5_percent(seed):
    # 1 % noise on force, acceleration and displacement, 1 % accelerometer bias
    result = holdout_study(seed)
    for name, value in HOLDOUT_JOINT.items():
        np.testing.assert_allclose(
            result.identified[name],
            value,
            rtol=0.05,
            atol=0,
            err_msg=f"{name} with 1 % noise, seed {seed}",
        )


def test_result_serialises_with_the_documented_keys():
    ex = modulated_sine(10.0, 100.0, 20, 1000.0)
    sim = simulate({"k1": 1e5, "b1": 30.0}, 0.9, ex.force, ex.sample_rate)
    result = identify(sim.to_recording(), mass=0.9, terms="k1,b1")
    data = result.to_dict()
    assert data["mass"]["value"] == 0.9
    assert data["parameters"]["k1"]["unit"] == "N/m"
    assert data["terms"] == ["k1", "b1"]
    assert {"rms_residual", "r2"} <= set(data["fit"])
    assert "k1" in result.summary() and "N s/m" in result.summary()


def test_unknown_shape_parameter_is_an_input_error():
    ex = modulated_sine(10.0, 100.0, 20, 1000.0)
    sim = simulate({"k1": 1e5}, 0.9, ex.force, ex.sample_rate)
    with pytest.raises(InputError, match="x_zz"):
        identify(sim.to_recording(), mass=0.9, terms="k1", shape={"x_zz": 1e-3})


def test_exactly_collinear_terms_are_rank_deficient_in_every_engine(stream_recording):
    """k1 and k_db with x_db = 0 are one column: in memory and streamed in chunks of any
    size, the design is rank deficient (2 of 3) with an infinite condition number, k1 and
    k_db have no finite standard error (none in the JSON), and b1, which the data do
    identify, keeps the stderr of the fit with k1 alone (the streamed Gram's rounding gave
    a condition number of 1.6e8 and finite stderrs of 275 N/m to k1 and k_db)."""
    from forcestate.model import Parameter
    from forcestate.stream import ArraySource, identify_stream

    options = {"mass": 0.9, "terms": "k1,k_db,b1", "shape": {"x_db": 0.0}}
    options["estimator"] = "smoother"  # both engines' states the same
    alone = identify(stream_recording, mass=0.9, terms="k1,b1", estimator="smoother")
    results = {"memory": identify(stream_recording, **options)}
    for chunk_size in (250, 1000, 3001):
        source = ArraySource.of_recording(stream_recording)
        results[chunk_size] = identify_stream(source, chunk_size=chunk_size, **options)
    for engine, result in results.items():
        err = f"engine {engine}"
        assert result.fit.condition_number == np.inf, err
        assert any("rank deficient (2 of 3)" in w for w in result.warnings), err
        for name in ("k1", "k_db"):
            parameter = result.parameters[name]
            assert parameter.stderr == np.inf, f"{err}: {name} stderr"
            entry = parameter.to_dict()
            assert "stderr" not in entry and "ci95" not in entry, f"{err}: {name} JSON"
            assert Parameter.from_dict(name, entry).stderr is None, f"{err}: {name} reloaded"
        np.testing.assert_allclose(
            result.parameters["b1"].stderr,
            alone.parameters["b1"].stderr,
            rtol=1e-6,
            atol=0,
            err_msg=f"{err}: b1 stderr [N s/m] against the fit with k1 alone",
        )
        np.testing.assert_allclose(
            result.parameters["k1"].value + result.parameters["k_db"].value,
            alone.parameters["k1"].value,
            rtol=1e-6,
            atol=0,
            err_msg=f"{err}: k1 + k_db [N/m], the identified combination",
        )


@pytest.fixture(scope="module")
def deadband_recording():
    """k1, b1, a deadband spring (k_db 2e5 N/m past x_db 0.3 mm) and Coulomb friction, 10 Hz
    modulated sine, 3001 samples at 1 kHz, 1 % noise on every channel (seed 3)."""
    from forcestate.simulate import measure

    truth = {"k1": 1.0e5, "b1": 20.0, "k_db": 2.0e5, "x_db": 3.0e-4, "f_f": 5.0}
    excitation = modulated_sine(10.0, 100.0, 30, 1000.0)
    sim = simulate(truth, 0.9, excitation.force, excitation.sample_rate)
    noise = {"force": 0.01, "acceleration": 0.01, "displacement": 0.01}
    return measure(sim, noise=noise, rng=np.random.default_rng(3))


@pytest.mark.parametrize("terms", ["k1,b1,k_db,f_f", "auto"])
def test_displacement_objective_reports_an_estimated_shape_as_estimated(deadband_recording, terms):
    """x_db found from the data (by the shape search, or held from the term selection of
    the displacement objective) is not ``fixed`` and not in ``options.shape`` (both recorded
    it as given); a given x_db is."""
    result = identify(deadband_recording, mass=0.9, terms=terms, objective="displacement")
    assert "k_db" in result.model.terms, result.model.terms
    x_db = result.parameters["x_db"]
    assert not x_db.fixed and "fixed" not in x_db.to_dict(), f"{terms}: x_db estimated"
    assert result.options["shape"] == {}, f"{terms}: no shape given"
    np.testing.assert_allclose(x_db.value, 3.0e-4, rtol=0.01, atol=0, err_msg="x_db [m]")
    given = identify(
        deadband_recording, mass=0.9, terms=terms, objective="displacement", shape={"x_db": 3e-4}
    )
    assert given.parameters["x_db"].fixed and given.options["shape"] == {"x_db": 3e-4}, terms


def test_auto_terms_drop_the_given_shapes_of_terms_not_chosen(stream_recording):
    """--terms auto --shape x_db=...: the cubic + Coulomb joint chooses no deadband term, so
    the model has no x_db (it was kept as a fixed parameter of no term); the options keep
    the value given to the selection."""
    result = identify(stream_recording, mass=0.9, terms="auto", shape={"x_db": 3e-4})
    assert "k_db" not in result.model.terms and "b_db" not in result.model.terms
    assert "x_db" not in result.parameters, list(result.parameters)
    assert result.options["shape"] == {"x_db": 3e-4}
    assert "x_db" not in result.to_dict()["parameters"]
