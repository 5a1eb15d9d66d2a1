"""The displacement objective leaves out the samples the equation-error fit leaves out: they
are zeroed in every column and in the force before the compliance filter (a filtered
residual has no rows to drop, the filter mixes neighbouring samples), so the friction
velocity floor (``sign_velocity_fraction``) decides what the objective sees, and the
sticking force of a friction joint, which no F_F sign(x') column describes, does not enter."""

from __future__ import annotations

import numpy as np
import pytest

from forcestate.excitation import modulated_sine
from forcestate.pipeline import identify
from forcestate.simulate import simulate

COULOMB = {"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10, "f_f": 5.0}


@pytest.fixture(scope="module")
def recording(stream_recording):
    return stream_recording  # conftest's cubic + Coulomb joint


def test_the_fraction_decides_the_fitted_samples_and_the_warning_says_so(recording):
    runs = {
        fraction: identify(
            recording,
            mass=0.9,
            terms="k1,b1,k3,f_f",
            objective="displacement",
            sign_velocity_fraction=fraction,
        )
        for fraction in (0.05, 0.3)
    }
    low, high = runs[0.05], runs[0.3]
    assert low.used.sum() > high.used.sum()
    assert low.force_map.count.sum() > high.force_map.count.sum()  # the map drops more
    assert low.model.values()["b1"] != high.model.values()["b1"], "other samples zeroed"
    for result in runs.values():
        notes = [w for w in result.warnings if w.startswith("displacement objective")]
        assert len(notes) == 1 and "zeroed before the filter" in notes[0]
        np.testing.assert_allclose(
            result.model.values()["f_f"], 5.0, rtol=0.05, atol=0, err_msg="f_f [N], 1 % noise"
        )


def test_displacement_objective_on_a_noise_free_coulomb_joint():
    """Noise-free cubic + Coulomb joint, 10 Hz: the displacement objective recovers every
    coefficient as the equation-error fit does (with the sticks in the filtered residual it
    gave k1 101840 N/m, b1 14.0 N s/m, k3 2.38e10 N/m^3 and F_F 3.74 N)."""
    excitation = modulated_sine(10.0, 100.0, 100, 1000.0)
    sim = simulate(COULOMB, 0.9, excitation.force, excitation.sample_rate)
    result = identify(sim.to_recording(), mass=0.9, terms=tuple(COULOMB), objective="displacement")
    for name, value in COULOMB.items():
        np.testing.assert_allclose(
            result.parameters[name].value,
            value,
            rtol=1e-3,
            atol=0,
            err_msg=f"{name} [SI], displacement objective",
        )


def test_negligible_friction_keeps_every_sample_in_the_filtered_residual():
    """A joint whose friction terms carry under ``STICK_SHARE`` of F_T (here none: a
    spring-damper fitted with an f_f column) is fitted on every sample, as before the
    sticks were zeroed: zeroing the friction floor at every reversal for a friction term
    of a percent cost the Silverbox's ``--terms auto`` its free-run floor (0.36 mV for
    0.30).  A Coulomb joint (F_F 5 N, ~10 % of F_T) has its floor zeroed."""
    from forcestate.fit.objective import STICK_SHARE, stick_rows

    excitation = modulated_sine(10.0, 100.0, 40, 1000.0)
    plain = {"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10}
    runs = {}
    for name, truth in (("plain", plain), ("coulomb", COULOMB)):
        sim = simulate(truth, 0.9, excitation.force, excitation.sample_rate)
        equation = identify(sim.to_recording(), mass=0.9, terms="k1,b1,k3,f_f")
        result = identify(
            sim.to_recording(), mass=0.9, terms="k1,b1,k3,f_f", objective="displacement"
        )
        runs[name] = (stick_rows(equation), result)
    kept, plain_result = runs["plain"]
    assert kept is None, f"friction under {STICK_SHARE:.0%} of F_T: every sample"
    notes = [w for w in plain_result.warnings if w.startswith("displacement objective")]
    assert len(notes) == 1 and "over every sample" in notes[0], notes
    kept, coulomb_result = runs["coulomb"]
    assert kept is not None and not kept.all(), "the Coulomb joint's floor is zeroed"
    notes = [w for w in coulomb_result.warnings if w.startswith("displacement objective")]
    assert len(notes) == 1 and "zeroed before the filter" in notes[0], notes
    for name, value in plain.items():
        np.testing.assert_allclose(
            plain_result.parameters[name].value,
            value,
            rtol=1e-3,
            atol=0,
            err_msg=f"{name} [SI], spring-damper fitted on every sample",
        )


def test_terms_auto_zeroes_the_sticks_of_a_joint_that_sticks():
    """``--terms auto --fit-mass --objective displacement`` on a Coulomb joint: the sticks
    are zeroed for every candidate when the equation-error choice's friction carries over
    ``STICK_SHARE`` of F_T (``selection_stick_rows``), so the selection keeps f_f (with
    the sticks in every candidate's filtered residual it chose b3, b_db and g in its
    place); a spring-damper's selection keeps every sample."""
    excitation = modulated_sine(10.0, 100.0, 40, 1000.0)
    sim = simulate(COULOMB, 0.9, excitation.force, excitation.sample_rate)
    result = identify(sim.to_recording(), fit_mass=True, terms="auto", objective="displacement")
    assert set(COULOMB) <= set(result.model.terms), result.model.terms
    assert not {"b_db", "g", "b3"} & set(result.model.terms), result.model.terms
    np.testing.assert_allclose(
        result.model.mass.value, 0.9, rtol=2e-2, atol=0, err_msg="mass [kg], auto"
    )


def test_selection_stick_rows_follows_the_friction_share():
    import forcestate.pipeline as pipeline

    excitation = modulated_sine(10.0, 100.0, 40, 1000.0)
    seen = {}
    original = pipeline.selection_stick_rows

    def spy(*args, **keywords):
        seen["kept"] = original(*args, **keywords)
        return seen["kept"]

    for name, truth in (("plain", {"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10}), ("coulomb", COULOMB)):
        sim = simulate(truth, 0.9, excitation.force, excitation.sample_rate)
        pipeline.selection_stick_rows = spy
        try:
            identify(sim.to_recording(), mass=0.9, terms="auto", objective="displacement")
        finally:
            pipeline.selection_stick_rows = original
        seen[name] = seen.pop("kept")
    assert seen["plain"] is None, "a spring-damper's selection keeps every sample"
    assert seen["coulomb"] is not None and not seen["coulomb"].all(), "the sticks zeroed"
