"""One model fitted jointly over several records: the records' statistics are the joint fit's."""

from __future__ import annotations

import numpy as np
import pytest

from forcestate.excitation import modulated_sine
from forcestate.multirecord import identify_joint
from forcestate.simulate import measure, simulate

TRUTH = {"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10, "f_f": 5.0}
MASS = 0.9


@pytest.fixture(scope="module")
def friction_records():
    """The cubic + Coulomb joint at 5, 10 and 12 Hz (20 cycles each), 0.5 % noise."""
    out = []
    for k, frequency in enumerate((5.0, 10.0, 12.0)):
        excitation = modulated_sine(frequency, 100.0, 20, 100.0 * frequency)
        sim = simulate(TRUTH, MASS, excitation.force, excitation.sample_rate)
        noise = {"force": 0.005, "acceleration": 0.005, "displacement": 0.005}
        out.append(measure(sim, noise=noise, rng=np.random.default_rng(20 + k)))
    return out


@pytest.mark.parametrize("fraction", [0.05, 0.3])
def test_records_count_the_joint_fits_samples(friction_records, fraction):
    """B7: each record's statistics and map are on the samples the joint fit used of it
    (its sign-velocity fraction and guard), so the counts add up, and the options say so."""
    result = identify_joint(
        friction_records,
        mass=MASS,
        terms=list(TRUTH),
        sign_velocity_fraction=fraction,
        map_bins=(10, 12),
    )
    n_total = sum(r.n_samples for r in friction_records)
    used = [view.used for view in result.records]
    assert sum(view.fit.n_used for view in result.records) == result.fit.n_used
    assert result.fit.n_excluded == n_total - result.fit.n_used > 0
    for view, mask, record in zip(result.records, used, friction_records, strict=True):
        assert view.fit.n_used == int(mask.sum())
        assert view.fit.n_used + view.fit.n_excluded == record.n_samples
        assert int(view.force_map.count.sum()) == view.fit.n_used, "map on other samples"
        assert view.force_map.count.shape == (10, 12)
        # the joint fit drops every sample under the floor, and one either side of it
        floor = fraction * np.max(np.abs(view.states.velocity))
        slow = np.flatnonzero(np.abs(view.states.velocity) < floor)
        guard = np.clip(np.concatenate([slow - 1, slow, slow + 1]), 0, mask.size - 1)
        assert not mask[guard].any(), "a sample beside a slow one was fitted"
    options = result.to_dict()["options"]
    assert options["sign_velocity_fraction"] == fraction
    assert options["map_bins"] == [10, 12]
    assert options["sign_velocity_guard_samples"] == 1


def test_a_higher_fraction_leaves_out_more_of_every_record(friction_records):
    low, high = (
        identify_joint(friction_records, mass=MASS, terms=list(TRUTH), sign_velocity_fraction=s)
        for s in (0.05, 0.3)
    )
    for a, b in zip(low.records, high.records, strict=True):
        assert b.fit.n_used < a.fit.n_used, (a.fit.n_used, b.fit.n_used)
    assert high.fit.n_used < low.fit.n_used
