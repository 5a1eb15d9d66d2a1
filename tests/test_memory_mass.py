"""The jointly fitted mass of ``memory`` on a joint with Coulomb friction.

Without a friction column the plane F = M a + k x + b x' + c left the friction's harmonics,
which the response's acceleration shares, in the residual, and the band filter spread the
sticking force near every reversal into the fitted rows: on the noise-free records below
the joint mass came out 0.43 kg for 0.9 kg (11.8 kg on the 3 Hz record alone).  The fit now
has a Coulomb level per test, on identify's samples for a friction fit, with the samples
left out zeroed before the filter (``fit.problem.masked_band``).
"""

from __future__ import annotations

import numpy as np
import pytest

from forcestate.excitation import modulated_sine
from forcestate.memory import analyse_memory
from forcestate.memory.analysis import _prepare
from forcestate.memory.linear import fit_joint_mass
from forcestate.memory.stats import forcing_frequency
from forcestate.simulate import measure, simulate

MASS = 0.9
FRICTION = {"k1": 1e5, "b1": 20.0, "f_f": 5.0}
PLAIN = {"k1": 1e5, "b1": 20.0}
FREQUENCIES = (3.0, 10.0, 30.0)


def noise_free(parameters):
    """Noise-free records at FREQUENCIES, 50 N peak, 100 samples a cycle."""
    out = []
    for f in FREQUENCIES:
        ex = modulated_sine(f, 50.0, 20, 100.0 * f)
        out.append(measure(simulate(parameters, MASS, ex.force, ex.sample_rate)))
    return out


@pytest.fixture(scope="module")
def friction_records():
    return noise_free(FRICTION)


@pytest.fixture(scope="module")
def plain_records():
    return noise_free(PLAIN)


def _prepared(recording):
    return _prepare(recording, None, forcing_frequency(recording.force, recording.sample_rate))


def test_joint_mass_of_a_coulomb_joint_is_the_true_mass(friction_records):
    joint = analyse_memory(friction_records).joint_mass
    # was 0.43 +- 0.02 kg; the 3 Hz test (inertia 1-2 % of its force) is off by 2e-3
    # relative, as identify --fit-mass --terms k1,b1,f_f on it, the others by < 2e-4
    np.testing.assert_allclose(
        joint.mass, MASS, rtol=3e-4, atol=0.0, err_msg="joint mass with friction [kg]"
    )
    assert joint.stderr < 1e-3, joint


@pytest.mark.parametrize(
    ("index", "rtol"),
    [(0, 5e-3), (1, 1e-4), (2, 5e-4)],
    ids=[f"{f:g}Hz" for f in FREQUENCIES],
)
def test_each_coulomb_record_alone_gives_the_true_mass(friction_records, index, rtol):
    # one test at a time the old fit gave 11.8, 1.01 and 0.20 kg
    joint = fit_joint_mass([_prepared(friction_records[index])])
    assert joint.band_hz[0] is not None, joint  # the band filter ran
    np.testing.assert_allclose(
        joint.mass, MASS, rtol=rtol, atol=0.0, err_msg=f"mass, {FREQUENCIES[index]} Hz test"
    )


def test_the_mass_fit_leaves_out_the_samples_near_zero_velocity(friction_records):
    prepared = _prepared(friction_records[0])
    assert np.all(prepared.used[prepared.mass_used]), "mass samples are valid samples"
    assert 0 < np.count_nonzero(prepared.mass_used) < np.count_nonzero(prepared.used)
    slow = np.abs(prepared.velocity) < 0.05 * np.abs(prepared.velocity[prepared.used]).max()
    assert not np.any(prepared.mass_used & slow), "a sample near zero velocity is fitted"


def test_joint_mass_without_friction_is_kept(plain_records):
    result = analyse_memory(plain_records)
    np.testing.assert_allclose(
        result.joint_mass.mass, MASS, rtol=1e-5, atol=0.0, err_msg="joint mass, no friction"
    )
    assert result.kind == "none", result.summary()
