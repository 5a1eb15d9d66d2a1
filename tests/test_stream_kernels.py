"""The compiled stream kernels against their plain references.

The fast two-input observer (FIR + all-pole) against the general per-pair
direct-form-II-transposed kernel, and the vectorized cell index against
``numpy.searchsorted`` (:func:`forcestate.forcemap.cell_index`).
"""

from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from forcestate.excitation import modulated_sine
from forcestate.forcemap import cell_index, grid_edges
from forcestate.simulate import measure, simulate
from forcestate.stream.chunked import plan_identification
from forcestate.stream.kernels import _BLOCK, _cells, _dot, _guess_tolerance
from forcestate.stream.observer_kernels import _filter_233, _filter_block
from forcestate.stream.source import ArraySource, initial_state


@pytest.fixture(scope="module")
def observer():
    """(form, inputs, initial state) of the observer on a simulated cubic joint."""
    ex = modulated_sine(10.0, 100.0, 150, 1000.0)  # 15000 samples
    sim = simulate({"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10}, 0.9, ex.force, ex.sample_rate)
    noise = {"force": 0.01, "acceleration": 0.01, "displacement": 0.01}
    rec = measure(sim, noise=noise, rng=np.random.default_rng(5))
    source = ArraySource(rec.sample_rate, rec.force, rec.acceleration, rec.displacement)
    plan = plan_identification(source, mass=0.9, terms="k1,b1,k3", test_frequency=10.0)
    inputs = [np.ascontiguousarray(source.arrays[role]) for role in plan.channels]
    state = initial_state(plan.form, source, plan.sample_rate, plan.channels, plan.gains.dd)
    state[-1] = 0.0  # free response off: _filter_233 leaves it to _free_response
    return plan.form, inputs, state


def _direct_form(form, inputs, start, length, at_start, at_end, state):
    """The general kernel on the same samples (it reads two neighbours either side)."""
    padded = np.zeros((2, length + 4))
    lo, hi = max(start - 2, 0), min(start + length + 2, inputs[0].size)
    for j, values in enumerate(inputs):
        padded[j, lo - (start - 2) : hi - (start - 2)] = values[lo:hi]
    out, state = np.empty((length, 3)), state.copy()
    _filter_block(padded, at_start, at_end, form.num, form.den, form.ad, form.cd, state, out)
    return out, state


def _summed_delays(state):
    return state[:18].reshape(2, 9).sum(axis=0)


@pytest.mark.parametrize(
    "length", [1, 2, 3, 4, 5, _BLOCK - 1, _BLOCK, _BLOCK + 1, _BLOCK + 3, 3 * _BLOCK + 7]
)
@pytest.mark.parametrize("where", ["start", "middle", "end"])
def test_two_input_filter_equals_direct_form(observer, length, where):
    form, inputs, first_state = observer
    n = inputs[0].size
    start = {"start": 0, "middle": 5000, "end": n - length}[where]
    at_start, at_end = start == 0, start + length == n
    if length < 3 and at_start and at_end:
        pytest.skip("a record shorter than the pre-correction stencil")
    state = first_state
    if start:  # a mid-record state with nonzero delays, from the reference
        state = _direct_form(form, inputs, 0, start, True, False, first_state)[1]
    expected, expected_state = _direct_form(form, inputs, start, length, at_start, at_end, state)
    out, got_state = np.empty((length, 3)), state.copy()
    _filter_233(*inputs, start, length, at_start, at_end, form.num, form.den, got_state, out)
    scale = np.max(np.abs(expected), axis=0)
    for i, name in enumerate(("displacement", "velocity", "bias")):
        np.testing.assert_allclose(
            out[:, i], expected[:, i], rtol=0, atol=1e-11 * scale[i], err_msg=f"{name} {where}"
        )
    np.testing.assert_allclose(
        _summed_delays(got_state),
        _summed_delays(expected_state),
        rtol=0,
        atol=1e-11 * np.max(np.abs(_summed_delays(expected_state))),
        err_msg=f"carried delays after {length} samples ({where})",
    )


def test_two_input_filter_carries_state_across_chunks(observer):
    form, inputs, state = observer
    n = inputs[0].size
    whole = np.empty((n, 3))
    _filter_233(*inputs, 0, n, True, True, form.num, form.den, state.copy(), whole)
    pieces, carried = [], state.copy()
    cuts = [0, 1, 4, 2050, 2051, 9000, n]
    for lo, hi in pairwise(cuts):
        out = np.empty((hi - lo, 3))
        _filter_233(*inputs, lo, hi - lo, lo == 0, hi == n, form.num, form.den, carried, out)
        pieces.append(out)
    chunked = np.vstack(pieces)
    scale = np.max(np.abs(whole), axis=0)
    for i, name in enumerate(("displacement", "velocity", "bias")):
        np.testing.assert_allclose(
            chunked[:, i], whole[:, i], rtol=0, atol=1e-12 * scale[i], err_msg=f"{name} chunked"
        )


def _cells_of(displacement, velocity, edges):
    index = np.empty(displacement.size, np.int64)
    flag = np.empty(displacement.size, np.bool_)
    tolerance = max(_guess_tolerance(edges[0]), _guess_tolerance(edges[1]))
    _cells(displacement, velocity, displacement.size, *edges, tolerance, index, flag)
    return index


@settings(max_examples=60, deadline=None)
@given(
    offset=st.sampled_from([0.0, 1e-3, 0.25, 10.0]),
    span=st.sampled_from([1e-6, 1e-3, 2.0]),
    bins=st.tuples(st.integers(1, 60), st.integers(1, 60)),
    seed=st.integers(0, 2**31),
)
def test_cell_index_equals_searchsorted(offset, span, bins, seed):
    rng = np.random.default_rng(seed)
    n = 700
    x = offset + span * rng.uniform(-1.0, 1.0, n)
    v = span * rng.uniform(-1.0, 1.0, n)
    edges = grid_edges(x[:500], v[:500], bins)
    # rows on, one ulp either side of, and beyond the edges
    on = rng.choice(edges[0], 60), rng.choice(edges[1], 60)
    x[500:560], v[500:560] = on
    x[560:620] = np.nextafter(on[0], np.where(rng.random(60) < 0.5, -np.inf, np.inf))
    v[560:620] = np.nextafter(on[1], np.where(rng.random(60) < 0.5, -np.inf, np.inf))
    x[620:] = offset + 2.0 * span * rng.uniform(-1.0, 1.0, 80)
    v[620:] = 2.0 * span * rng.uniform(-1.0, 1.0, 80)
    np.testing.assert_array_equal(
        _cells_of(x, v, edges), cell_index(x, v, *edges), err_msg="cell of each row"
    )


def test_dot_equals_numpy():
    rng = np.random.default_rng(1)
    a, b = rng.standard_normal(_BLOCK), rng.standard_normal(_BLOCK)
    for m in (0, 1, 7, _BLOCK):
        np.testing.assert_allclose(
            _dot(a, b, m), a[:m] @ b[:m], rtol=1e-12, atol=1e-12 * m, err_msg=f"dot of {m}"
        )


@pytest.mark.parametrize("decay_steps", [20.0, 2000.0, 20000.0])
def test_two_input_filter_equals_lfilter_for_slow_observers(decay_steps):
    """Poles up to 0.99985: the all-pole recursion stays within 1e-11 of scipy's lfilter."""
    from scipy import signal

    from forcestate.estimation.observer import observer_gains
    from forcestate.stream.source import filter_form

    form = filter_form(observer_gains(10.0, 1000.0, decay_steps=decay_steps))
    rng = np.random.default_rng(2)
    t = np.arange(50_000) / 1000.0
    wave = np.sin(2 * np.pi * 10.0 * t)
    acceleration = -3.9 * wave + 0.05 + 0.01 * rng.standard_normal(t.size)
    displacement = 1e-3 * wave + 1e-6 * rng.standard_normal(t.size)
    inputs = [acceleration, displacement]
    state = np.zeros(form.n_delays + form.ad.shape[0] + 2)
    out = np.empty((t.size, 3))
    _filter_233(*inputs, 0, t.size, True, True, form.num, form.den, state, out)
    expected = np.zeros((t.size, 3))
    for j, u in enumerate(inputs):
        second = np.empty_like(u)
        second[1:-1] = (u[2:] - 2.0 * u[1:-1]) + u[:-2]
        second[0], second[-1] = second[1], second[-2]  # nearest centred difference at the ends
        for i in range(3):
            expected[:, i] += signal.lfilter(form.num[j, i], form.den, u - second / 12.0)
    scale = np.max(np.abs(expected), axis=0)
    for i, name in enumerate(("displacement", "velocity", "bias")):
        np.testing.assert_allclose(
            out[:, i], expected[:, i], rtol=0, atol=1e-11 * scale[i], err_msg=f"{name} vs lfilter"
        )
