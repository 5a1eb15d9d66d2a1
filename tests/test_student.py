"""The Student-t quantile (forcestate.fit.student) against scipy's stdtrit."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import stdtrit

from forcestate.fit.student import CLOSED_FORM_MAX_DOF, CLOSED_FORM_MAX_PROBABILITY, t_quantile


@pytest.mark.parametrize("probability", [0.975, 0.995, 0.9, 0.6, 0.9999])
def test_closed_form_equals_stdtrit(probability):
    dofs = np.arange(1, CLOSED_FORM_MAX_DOF + 1)
    ours = np.array([t_quantile(int(d), probability) for d in dofs])
    np.testing.assert_allclose(
        ours,
        stdtrit(dofs, probability),
        rtol=1e-12,
        atol=0.0,
        err_msg=f"t quantile at p={probability} against scipy.special.stdtrit",
    )


def test_published_value():
    """t_{0.975, 29} = 2.045 (Student t table, e.g. NIST/SEMATECH e-Handbook 1.3.6.7.2)."""
    np.testing.assert_allclose(
        t_quantile(29, 0.975), 2.045, atol=5e-4, rtol=0.0, err_msg="t(0.975, 29)"
    )


@settings(max_examples=60, deadline=None)
@given(
    dof=st.integers(min_value=1, max_value=CLOSED_FORM_MAX_DOF),
    probability=st.floats(min_value=0.6, max_value=CLOSED_FORM_MAX_PROBABILITY),
)
def test_property_matches_stdtrit(dof, probability):
    np.testing.assert_allclose(
        t_quantile(dof, probability),
        stdtrit(dof, probability),
        rtol=1e-11,
        atol=0.0,
        err_msg=f"dof={dof} p={probability}",
    )


def test_outside_the_closed_form_is_scipy():
    for dof, probability in [
        (2.5, 0.975),
        (CLOSED_FORM_MAX_DOF + 1, 0.975),
        (10, 0.2),
        (10, 1 - 1e-9),
    ]:
        assert t_quantile(dof, probability) == float(stdtrit(dof, probability))


@pytest.mark.parametrize("probability", [0.5 + 1e-6, 0.51, 0.6, 0.8, 0.975, 0.999, 0.9999])
def test_exact_one_and_two_degrees_of_freedom(probability):
    """Closed-form quantiles: tan(pi (p - 1/2)) for 1 dof and (2p - 1) / sqrt(2p(1 - p)) for 2
    (near p = 1/2 these are where stdtrit itself is off by ~1e-11)."""
    np.testing.assert_allclose(
        t_quantile(1, probability),
        np.tan(np.pi * (probability - 0.5)),
        rtol=1e-12,
        atol=0.0,
        err_msg=f"1 dof at p={probability}",
    )
    exact = (2 * probability - 1) / np.sqrt(2 * probability * (1 - probability))
    np.testing.assert_allclose(
        t_quantile(2, probability),
        exact,
        rtol=1e-12,
        atol=0.0,
        err_msg=f"2 dof at p={probability}",
    )
