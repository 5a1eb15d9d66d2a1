"""Tests of forcestate.signals' small helpers against numpy."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from forcestate.errors import InputError
from forcestate.signals import median

finite = st.floats(-1e6, 1e6, allow_nan=False, width=64)


@settings(max_examples=300, deadline=None)
@given(arrays(np.float64, st.integers(1, 60), elements=finite | st.sampled_from([0.0, 1.0])))
def test_median_is_numpy_median_bit_for_bit(values):
    expected = float(np.median(values))
    assert median(values) == expected, "median of a copy differs from numpy.median"
    work = values.copy()
    assert median(work, overwrite=True) == expected, "in-place median differs"
    assert sorted(work) == sorted(values), "in place: a permutation of the values"


@settings(max_examples=100, deadline=None)
@given(
    arrays(np.float64, st.integers(1, 40), elements=finite),
    st.data(),
)
def test_median_is_nan_when_any_value_is(values, data):
    where = data.draw(st.integers(0, values.size - 1))
    values[where] = np.nan
    assert np.isnan(median(values)), "a NaN among the values must give NaN, as numpy does"


def test_median_of_a_large_record_and_of_nothing():
    rng = np.random.default_rng(3)
    for n in (1_000_000, 1_000_001):
        values = rng.standard_normal(n)
        assert median(values) == float(np.median(values)), f"n = {n}"
    with pytest.raises(InputError, match="no values"):
        median(np.zeros(0))


def test_median_does_not_load_numpy_ma():
    """The reason it exists: numpy.median imports numpy.ma (15-20 ms of a fresh command)."""
    code = (
        "import sys, numpy as np\n"
        "from forcestate.signals import median\n"
        "median(np.arange(5.0))\n"
        "print('numpy.ma' in sys.modules)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "False"
