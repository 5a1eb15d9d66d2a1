"""Given shape parameters are checked once (``model.checked_shapes``) by every entry point:
in memory, streamed and the joint fit of several records."""

from __future__ import annotations

import numpy as np
import pytest

from forcestate.errors import InputError
from forcestate.model import checked_shapes


@pytest.fixture(scope="module")
def deadband_recording():
    from forcestate.excitation import modulated_sine
    from forcestate.simulate import measure, simulate

    ex = modulated_sine(10.0, 100.0, 30, 1000.0)
    truth = {"k_db": 1.0e5, "b1": 20.0, "f_f": 5.0, "x_db": 1e-4}
    sim = simulate(truth, 0.9, ex.force, ex.sample_rate)
    noise = {"force": 0.01, "acceleration": 0.01, "displacement": 0.01}
    return measure(sim, noise=noise, rng=np.random.default_rng(1))


BAD = [
    ({"x_db": -1.0}, "k_db,b1,f_f", "must be >= 0 m"),
    ({"x_db": 1e-3}, "k1,b1,f_f", r"no fitted term uses it \(it shapes k_db, b_db\)"),
    ({"foo": 1.0}, "k1,b1", "unknown shape parameter 'foo'; valid: x_db"),
    ({"x_db": "abc"}, "k_db,b1", "must be a number"),
]


@pytest.mark.parametrize(("shape", "terms", "message"), BAD)
def test_checked_shapes_refuses_in_one_line(shape, terms, message):
    with pytest.raises(InputError, match=message) as info:
        checked_shapes(shape, terms.split(","))
    assert "\n" not in str(info.value)


def test_checked_shapes_returns_floats_for_the_terms_that_use_them():
    assert checked_shapes({"x_db": 1}, ["k_db", "b1"]) == {"x_db": 1.0}
    assert checked_shapes(None, ["k1"]) == {}


@pytest.mark.parametrize("entry", ["memory", "streamed", "joint"])
@pytest.mark.parametrize(("shape", "terms", "message"), BAD[:2])
def test_every_entry_point_refuses_a_bad_shape(deadband_recording, entry, shape, terms, message):
    """Before, the joint fit took x_db = -1 (R^2 0.05) and every path fitted a model with a
    shape parameter no term used."""
    from forcestate.multirecord import identify_joint
    from forcestate.pipeline import identify
    from forcestate.stream import ArraySource, identify_stream

    rec = deadband_recording
    run = {
        "memory": lambda: identify(rec, mass=0.9, terms=terms, shape=shape),
        "streamed": lambda: identify_stream(
            ArraySource.of_recording(rec), mass=0.9, terms=terms, shape=shape, chunk_size=700
        ),
        "joint": lambda: identify_joint([rec, rec], mass=0.9, terms=terms.split(","), shape=shape),
    }[entry]
    with pytest.raises(InputError, match=message):
        run()
