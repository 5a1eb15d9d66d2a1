"""The displacement objective fits every sample between the record's edges: the
sign-velocity fraction cannot drop rows of a filtered residual, and the result says so
(the audit found the option silently without effect on the coefficients)."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="module")
def recording(stream_recording):
    return stream_recording  # conftest's cubic + Coulomb joint


def test_the_fraction_shapes_the_map_only_and_the_warning_says_so(recording):
    from forcestate.pipeline import identify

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
    for name, value in low.model.values().items():
        np.testing.assert_allclose(
            high.model.values()[name], value, rtol=0, atol=0, err_msg=f"{name}: same rows"
        )
    assert low.force_map.count.sum() > high.force_map.count.sum()  # the map drops more
    for result in runs.values():
        notes = [w for w in result.warnings if w.startswith("displacement objective")]
        assert len(notes) == 1 and "the sign-velocity fraction shapes the map only" in notes[0]
