"""Properties of the identification that hold whatever the data (hypothesis).

- The fit is equivariant to the units of the input: force in F_u and motion in x_u units
  give every coefficient times F_u / x_u^n (n its power of x or x'), and the mass times
  F_u / x_u, because least squares, the friction threshold (a fraction of max |x'|) and
  the estimator (linear, noise levels read from the data) all scale.
- The streamed fit does not depend on the chunk size.
- The pooled fit of ``batch`` does not depend on the order of its records.
(Superposition of the terms is in test_terms.py; the smoother against a textbook RTS on
random models in test_smoother.py.)
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from forcestate.excitation import modulated_sine
from forcestate.pipeline import identify
from forcestate.recording import Recording
from forcestate.simulate import measure, simulate
from forcestate.stream import ArraySource, identify_arrays

TRUTH = {"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10, "f_f": 5.0}
MASS = 0.9
# the power of the length unit in each coefficient's unit (N/m, N s/m, N/m^3, N)
LENGTH_POWER = {"k1": 1, "b1": 1, "k3": 3, "f_f": 0}
NOISE = {"force": 0.01, "acceleration": 0.01, "displacement": 0.01}


def _recording(seed=3, cycles=20, frequency=10.0, amplitude=100.0):
    excitation = modulated_sine(frequency, amplitude, cycles, 1000.0)
    sim = simulate(TRUTH, MASS, excitation.force, excitation.sample_rate)
    return measure(sim, noise=NOISE, rng=np.random.default_rng(seed))


@pytest.fixture(scope="module")
def recording():
    return _recording()


@pytest.fixture(scope="module")
def reference(recording):
    return identify(recording, mass=MASS, terms=tuple(TRUTH))


@settings(
    max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    force_unit=st.sampled_from([1e-3, 1.0, 4.448, 1e3]),  # kN, N, lbf, mN per N
    length_unit=st.sampled_from([1e-3, 1.0, 0.0254, 1e3]),  # km, m, in, mm per m
)
def test_fit_is_equivariant_to_the_units_of_the_input(
    recording, reference, force_unit, length_unit
):
    scaled = Recording.from_arrays(
        sample_rate=recording.sample_rate,
        force=force_unit * recording.force,
        acceleration=length_unit * recording.acceleration,
        displacement=length_unit * recording.displacement,
    )
    result = identify(scaled, mass=MASS * force_unit / length_unit, terms=tuple(TRUTH))
    for name, power in LENGTH_POWER.items():
        expected = reference.parameters[name].value * force_unit / length_unit**power
        # a relative 1e-6: the estimator's noise levels and GCV jerk intensity are read
        # from the data by iterative searches, equal in every unit to their tolerance
        np.testing.assert_allclose(
            result.parameters[name].value,
            expected,
            rtol=1e-6,
            atol=0,
            err_msg=f"{name} in units F x {force_unit}, x x {length_unit}",
        )
        np.testing.assert_allclose(
            result.parameters[name].stderr,
            reference.parameters[name].stderr * force_unit / length_unit**power,
            rtol=1e-5,
            atol=0,
            err_msg=f"stderr of {name}",
        )
    assert result.fit.n_used == reference.fit.n_used


@settings(
    max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(chunk_size=st.integers(40, 25000), workers=st.sampled_from([1, 2]))
def test_stream_is_invariant_to_the_chunk_size(recording, chunk_size, workers):
    arrays = (recording.force, recording.acceleration, recording.displacement)
    options = {"sample_rate": recording.sample_rate, "mass": MASS, "terms": "k1,b1,k3,f_f"}
    whole = identify_arrays(*arrays, **options, chunk_size=1 << 20, cache_bytes=0)
    chunked = identify_arrays(
        *arrays, **options, chunk_size=chunk_size, cache_bytes=0, workers=workers
    )
    for name, value in whole.model.values().items():
        # the sums are added in a different order: rounding, 1e-9 of the value
        np.testing.assert_allclose(
            chunked.model.values()[name],
            value,
            rtol=1e-9,
            atol=0,
            err_msg=f"{name}, chunks of {chunk_size}",
        )
    assert chunked.fit.n_used == whole.fit.n_used


@pytest.fixture(scope="module")
def batch_records():
    return [
        _recording(seed, cycles=12, amplitude=a) for seed, a in ((1, 80.0), (2, 100.0), (5, 120.0))
    ]


@settings(
    max_examples=4, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(order=st.permutations([0, 1, 2]))
def test_batch_is_invariant_to_the_order_of_its_records(batch_records, order):
    from forcestate.stream.distributed import identify_batch

    def sources(indices):
        return [
            ArraySource(r.sample_rate, r.force, r.acceleration, r.displacement)
            for r in (batch_records[i] for i in indices)
        ]

    first = identify_batch(sources([0, 1, 2]), mass=MASS, terms="k1,b1,k3,f_f", chunk_size=700)
    permuted = identify_batch(sources(order), mass=MASS, terms="k1,b1,k3,f_f", chunk_size=700)
    for name, value in first.coefficients.items():
        np.testing.assert_allclose(
            permuted.coefficients[name],
            value,
            rtol=1e-10,
            atol=0,
            err_msg=f"pooled {name}, order {order}",
        )
    np.testing.assert_allclose(
        permuted.uncertainty.stderr,
        first.uncertainty.stderr,
        rtol=1e-8,
        atol=0,
        err_msg="pooled stderr [SI]",
    )
    assert permuted.pooled.n_used == first.pooled.n_used
    # and the pooled fit is the fit of the three records' rows together: the sums add
    assert first.pooled.n_used == sum(r.fit.n_used for r in first.records)
