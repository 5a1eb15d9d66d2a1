"""The friction diagnostic of the streamed engines: the velocity reversals of the used
samples, counted per chunk (:class:`forcestate.stream.source.SignRun` in
:class:`~forcestate.stream.source.FitSums`) and merged, equal
:func:`forcestate.fit.diagnostics.velocity_reversals` on the whole record, and a record
with fewer than 2 reversals gives the in-memory warnings list in every engine.
"""

from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from forcestate.fit.diagnostics import friction_warnings, velocity_reversals
from forcestate.pipeline import identify
from forcestate.stream import identify_arrays
from forcestate.stream.signs import SignRun, sign_run

TERMS = "k1,b1,k3,f_f"
TRUTH = {"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10, "f_f": 5.0}


def _reference(velocity: np.ndarray, used: np.ndarray) -> int:
    """Sign changes of the non-zero used velocities, on the whole record at once."""
    signs = np.sign(velocity[used])
    signs = signs[signs != 0]
    return int(np.count_nonzero(signs[1:] != signs[:-1]))


@st.composite
def split_records(draw):
    """(velocity, used, chunk bounds): signs from {-1, 0, +1} with random magnitudes,
    random used masks (some chunks with no used sample) and random chunk cuts."""
    n = draw(st.integers(0, 120))
    signs = np.array(draw(st.lists(st.sampled_from([-1.0, 0.0, 1.0]), min_size=n, max_size=n)))
    scale = np.array(
        draw(st.lists(st.floats(1e-300, 1e3, allow_nan=False), min_size=n, max_size=n))
    )
    used = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)), dtype=bool)
    cuts = sorted(set(draw(st.lists(st.integers(0, n), max_size=12))) | {0, n})
    return signs * scale, used, cuts


def _pieces(velocity, used, cuts):
    return [sign_run(velocity[a:b], used[a:b], a) for a, b in pairwise(cuts)]


@settings(max_examples=300, deadline=None)
@given(split_records())
def test_merged_count_equals_velocity_reversals(case):
    velocity, used, cuts = case
    expected = velocity_reversals(velocity, used)
    assert expected == _reference(velocity, used)
    pieces = _pieces(velocity, used, cuts)
    forward, backward = SignRun(), SignRun()
    for piece in pieces:  # chunks in record order (observer, spans, Dask)
        forward = forward.merged(piece)
    for piece in reversed(pieces):  # last-to-first (the smoother's chunks)
        backward = backward.merged(piece)
    assert forward.reversals == expected, (cuts, forward)
    assert backward == forward, (cuts, backward, forward)


def test_zero_velocities_are_skipped_not_reversals():
    velocity = np.array([1.0, 0.0, 1.0, 0.0, 0.0, -1.0, -0.0, 2.0])
    used = np.ones(velocity.size, dtype=bool)
    assert velocity_reversals(velocity, used) == 2
    for cut in range(velocity.size + 1):
        left = sign_run(velocity[:cut], used[:cut], 0)
        right = sign_run(velocity[cut:], used[cut:], cut)
        assert left.merged(right).reversals == 2, cut
        assert right.merged(left).reversals == 2, cut
    assert sign_run(np.zeros(4), used[:4]) == SignRun()  # no sign at all: an empty run


def test_friction_warning_text_is_the_in_memory_one():
    assert friction_warnings(["k1", "f_f"], 1) == [
        "friction term(s) f_f not identifiable: the fitted samples have 1 velocity reversal(s)"
    ]
    assert friction_warnings(["k1", "f_f"], 2) == []
    assert friction_warnings(["k1", "b1"], 0) == []


@pytest.fixture(scope="module")
def one_reversal():
    """A 0.6-cycle force: the fitted (smoothed) velocity turns once, 3001 samples at 1 kHz,
    1 % noise (seed 5), the joint of the streamed engines' record."""
    from forcestate.simulate import measure, simulate

    fs, n = 1000.0, 3001
    t = np.arange(n) / fs
    force = 40.0 * np.sin(2.0 * np.pi * 0.6 * t / t[-1])
    sim = simulate(TRUTH, 0.9, force, fs)
    noise = {"force": 0.01, "acceleration": 0.01, "displacement": 0.01}
    return measure(sim, noise=noise, rng=np.random.default_rng(5))


def _streamed(rec, **options):
    arrays = (rec.force, rec.acceleration, rec.displacement)
    return identify_arrays(*arrays, sample_rate=rec.sample_rate, mass=0.9, terms=TERMS, **options)


@pytest.mark.parametrize("estimator", ["smoother", "observer"])
def test_streamed_warnings_equal_in_memory(one_reversal, estimator):
    memory = identify(one_reversal, mass=0.9, terms=TERMS, estimator=estimator)
    count = velocity_reversals(memory.states.velocity, memory.used)
    if estimator == "smoother":  # the case of the warning
        assert count < 2
        assert any(w.startswith("friction term(s) f_f not identifiable") for w in memory.warnings)
    for chunk_size in (17, 1000):
        streamed = _streamed(one_reversal, estimator=estimator, chunk_size=chunk_size)
        assert streamed.statistics.fit_sums.velocity_reversals == count, chunk_size
        assert list(streamed.warnings) == list(memory.warnings), chunk_size
        assert streamed.to_dict()["warnings"] == list(memory.warnings), chunk_size


def test_fitted_mass_streamed_count_equals_in_memory(one_reversal):
    memory = identify(one_reversal, terms=TERMS, estimator="smoother", fit_mass=True)
    count = velocity_reversals(memory.states.velocity, memory.used)
    assert count < 2
    for chunk_size in (17, 1000):
        arrays = (one_reversal.force, one_reversal.acceleration, one_reversal.displacement)
        streamed = identify_arrays(
            *arrays,
            sample_rate=one_reversal.sample_rate,
            terms=TERMS,
            fit_mass=True,
            estimator="smoother",
            chunk_size=chunk_size,
        )
        assert streamed.statistics.fit_sums.velocity_reversals == count, chunk_size
        assert list(streamed.warnings) == list(memory.warnings), chunk_size


def test_dask_warnings_equal_in_memory(one_reversal):
    pytest.importorskip("dask")
    distributed = pytest.importorskip("distributed")
    from forcestate.stream import ArraySource
    from forcestate.stream.distributed import identify_dask

    rec = one_reversal
    source = ArraySource(rec.sample_rate, rec.force, rec.acceleration, rec.displacement)
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None
    )
    with cluster, distributed.Client(cluster):
        for estimator in ("observer", "smoother"):
            memory = identify(rec, mass=0.9, terms=TERMS, estimator=estimator)
            count = velocity_reversals(memory.states.velocity, memory.used)
            result = identify_dask(
                source, mass=0.9, terms=TERMS, chunk_size=400, estimator=estimator
            )
            assert result.options["n_chunks"] == 8
            assert result.statistics.fit_sums.velocity_reversals == count, estimator
            assert list(result.warnings) == list(memory.warnings), estimator
        # a fitted mass on Dask: the band-filtered passes of forcestate.stream.massfit
        memory = identify(rec, terms=TERMS, estimator="observer", fit_mass=True)
        count = velocity_reversals(memory.states.velocity, memory.used)
        result = identify_dask(source, terms=TERMS, fit_mass=True, chunk_size=400)
        assert result.statistics.fit_sums.velocity_reversals == count
        assert list(result.warnings) == list(memory.warnings)
