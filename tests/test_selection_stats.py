"""The term selection on mergeable per-chunk statistics against the in-memory selection."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from forcestate.errors import InputError
from forcestate.fit.auto_terms import select_on_rows
from forcestate.fit.blockstats import Blocks
from forcestate.fit.linear import breakaway_samples
from forcestate.fit.relevance import halves_of
from forcestate.fit.scorer import (
    SEARCH_TOLERANCE,
    _autocovariance,
    _span,
    _to,
    autocorrelation_time,
    time_from_autocovariance,
)
from forcestate.fit.selection import DEFAULT_LIBRARY, stick_velocity_scale
from forcestate.fit.selection_stats import (
    STREAM_LAGS,
    LagSums,
    SelectionChunk,
    _first_half,
    _StickScanner,
    _UsedRuns,
    select_from_chunks,
)
from forcestate.terms import get_term

SHAPE_FREE = tuple(n for n in DEFAULT_LIBRARY if not get_term(n).shape)
CHUNK_SIZES = (17, 1000, 2**20)


def _pieces(n, size):
    return [(a, min(a + size, n)) for a in range(0, n, size)]


@pytest.mark.parametrize("n", [5, 16, 61, 240, 1001, 12345])
def test_blocks_split_equals_blocks_of_the_half_labels(n):
    for n_first in sorted({0, 1, n // 3, (n + 1) // 2, n - 1, n}):
        half = (np.arange(n) >= n_first).astype(int)
        ref, got = Blocks(half), Blocks.split(n, n_first)
        for name in ("starts", "stops", "fine", "half", "batch", "fold", "count"):
            np.testing.assert_array_equal(
                getattr(got, name), getattr(ref, name), err_msg=f"{name}, n={n}, {n_first}"
            )
        assert got.n_rows == ref.n_rows


@pytest.mark.parametrize("size", [3, 17, 1000, 2047, 2049, 10**6])
def test_lag_sums_merged_over_pieces_equal_the_whole_series(size):
    rng = np.random.default_rng(4)
    r = rng.standard_normal(5000) + 0.3
    merged = None
    for a, b in _pieces(r.size, size):
        piece = LagSums.of(r[a:b])
        merged = piece if merged is None else merged.merged(piece)
    reference = _autocovariance(r - r.mean(), None)[:STREAM_LAGS]
    np.testing.assert_allclose(
        merged.autocovariance(),
        reference,
        rtol=0,
        atol=1e-13 * reference[0],
        err_msg=f"autocovariance [1] from pieces of {size} rows",
    )
    assert merged.n == r.size


@pytest.mark.parametrize("rho", [0.3, 0.99])
def test_streamed_autocorrelation_time_equals_the_in_memory_one(rho):
    rng = np.random.default_rng(2)
    white = rng.standard_normal(20000)
    ar = np.empty_like(white)
    ar[0] = white[0]
    for i in range(1, ar.size):
        ar[i] = rho * ar[i - 1] + white[i]
    merged = None
    for a, b in _pieces(ar.size, 1000):
        piece = LagSums.of(ar[a:b])
        merged = piece if merged is None else merged.merged(piece)
    np.testing.assert_allclose(
        time_from_autocovariance(merged.autocovariance(), ar.size),
        autocorrelation_time(ar),
        rtol=1e-10,
        atol=0,
        err_msg=f"tau of an AR(1), rho = {rho} [samples]",
    )


def test_used_runs_count_and_the_median_split():
    rng = np.random.default_rng(5)
    used = rng.random(3000) < 0.6
    sticks = np.sort(rng.choice(np.flatnonzero(~used), 40, replace=False))
    for size in (1, 17, 3000):
        runs = _UsedRuns()
        for a, b in _pieces(used.size, size):
            runs.add(used[a:b], a)
        runs.freeze()
        np.testing.assert_array_equal(runs.at_most(np.arange(3000)), np.cumsum(used))
        for stick in (sticks, sticks[:0], sticks[:7]):
            positions = np.sort(np.concatenate([np.flatnonzero(used), stick]))
            half = halves_of(positions)
            n_first = _first_half(runs, stick, positions.size)
            assert n_first == int(np.sum(half == 0)), (size, stick.size)


@pytest.mark.parametrize("size", [1, 5, 17, 1000, 10**6])
def test_stick_scanner_finds_the_breakaway_samples_of_the_whole_record(size):
    rng = np.random.default_rng(6)
    pieces = []
    for _ in range(60):  # slips of either sign, sticks of 2..40 samples, reversals
        pieces.append(np.full(rng.integers(3, 30), rng.choice([-1.0, 1.0])))
        pieces.append(rng.normal(0.0, 0.001, rng.integers(2, 40)))
    velocity = np.concatenate(pieces)
    used = np.abs(velocity) > 0.5
    used[rng.random(used.size) < 0.1] = False
    index, direction = breakaway_samples(velocity, used, 0.01)
    assert index.size > 10
    scanner = _StickScanner(0.01)
    x, target = rng.standard_normal(velocity.size), rng.standard_normal(velocity.size)
    for a, b in _pieces(velocity.size, size):
        scanner.feed(SelectionChunk(a, x[a:b], velocity[a:b], target[a:b], used[a:b]))
    got_index, got_direction, got_x, got_target, _ = scanner.sticks()
    np.testing.assert_array_equal(got_index, index)
    np.testing.assert_array_equal(got_direction, direction)
    np.testing.assert_array_equal(got_x, x[index])
    np.testing.assert_array_equal(got_target, target[index])


@functools.lru_cache(maxsize=2)
def _sticking_rows(fit_mass):
    """The in-memory selection's rows of a sticking Stribeck joint (FitData and options)."""
    import forcestate.pipeline as pipeline
    from forcestate.excitation import modulated_sine
    from forcestate.simulate import measure, simulate

    excitation = modulated_sine(10.0, 100.0, 60, 2000.0)
    truth = {"k1": 1e5, "b1": 20.0, "f_f": 11.9, "f_s": 37.0, "v_s": 0.009}
    sim = simulate(truth, 0.9, excitation.force, excitation.sample_rate)
    noise = {"force": 0.005, "acceleration": 0.005, "displacement": 0.005}
    recording = measure(sim, noise=noise, rng=np.random.default_rng(3))
    captured = {}
    original = pipeline.select_on_rows

    def spy(data, ranges, **options):
        captured.update(data=data, options=options)
        return original(data, ranges, **options)

    pipeline.select_on_rows = spy
    try:
        pipeline.identify(
            recording, terms="auto", **({"fit_mass": True} if fit_mass else {"mass": 0.9})
        )
    finally:
        pipeline.select_on_rows = original
    return captured["data"], {**captured["options"], "library": SHAPE_FREE}  # options copied


def _chunks_of(data, options, size):
    states, n = data.states, data.target.size
    fixed = options["fixed_mass"]
    mass_force = (
        None if fixed is None else options["mass_uncertainty"] * fixed * states.acceleration
    )

    def chunks():
        for a, b in _pieces(n, size):
            yield SelectionChunk(
                a,
                states.displacement[a:b],
                states.velocity[a:b],
                data.target[a:b],
                data.used[a:b],
                None if fixed is not None else states.acceleration[a:b],
                None if mass_force is None else mass_force[a:b],
            )

    return chunks


def _assert_same_document(got, ref, path="", cv_atol=1e-12):
    """Same keys, same strings and flags, every float within rtol 1e-9; a cv_gain (1 - the
    ratio of two cross-validated errors, often ~1e-5) within atol 1e-12 instead: it carries
    the two errors' relative rounding (~1e-15) amplified by their cancellation (``cv_atol``)."""
    if isinstance(ref, dict):
        assert set(got) == set(ref), (path, set(got) ^ set(ref))
        for key in ref:
            _assert_same_document(got[key], ref[key], f"{path}/{key}", cv_atol)
    elif isinstance(ref, (list, tuple)):
        assert len(got) == len(ref), path
        for i, (a, b) in enumerate(zip(got, ref, strict=True)):
            _assert_same_document(a, b, f"{path}/{i}", cv_atol)
    elif isinstance(ref, float) and not isinstance(ref, bool):
        if path.endswith("cv_gain"):
            np.testing.assert_allclose(got, ref, rtol=0, atol=cv_atol, err_msg=path)
        else:
            np.testing.assert_allclose(got, ref, rtol=1e-9, atol=0, err_msg=path)
    else:
        assert got == ref, (path, got, ref)


# ~35-65 s each; the fitted mass in make test-all (slow), and streamed with a fitted mass
# through the CLI in make test (tests/test_stream_autoselect.py)
@pytest.mark.parametrize(
    "fit_mass",
    [False, pytest.param(True, marks=pytest.mark.slow)],
    ids=["mass-given", "mass-fitted"],
)
def test_selection_from_chunks_equals_the_in_memory_selection(fit_mass):
    data, options = _sticking_rows(fit_mass)
    reference = select_on_rows(data, {}, **options)
    assert any(step.startswith("stick rows") for step in reference.path)  # sticks exercised
    states = data.states
    scale = stick_velocity_scale(states.velocity, data.used, states.velocity_std)
    for size in CHUNK_SIZES:
        got = select_from_chunks(
            _chunks_of(data, options, size),
            sample_rate=states.sample_rate,
            library=SHAPE_FREE,
            velocity_scale=scale,
        )
        assert got.terms == reference.terms, size
        _assert_same_document(got.to_dict(), reference.to_dict(), f"chunks of {size}")


@pytest.mark.parametrize("fit_mass", [False, True], ids=["mass-given", "mass-fitted"])
def test_selection_from_chunks_with_shape_candidates_picks_the_in_memory_set(fit_mass):
    """The whole library (x_db, v_s searched by one pass per value): the same terms and
    path; a searched shape value is a flat RSS's argmin, moved ~sqrt(eps) by the order of
    the sums (rtol 1e-6), cv_gain within atol 1e-10, every other number rtol 1e-9."""
    from forcestate.fit.problem import shape_ranges

    data, options = _sticking_rows(fit_mass)
    options = {**options, "library": DEFAULT_LIBRARY}
    ranges = shape_ranges(data, DEFAULT_LIBRARY, options["shape"])
    reference = select_on_rows(data, ranges, **options)
    assert reference.shape, "a shape value is searched"
    states = data.states
    scale = stick_velocity_scale(states.velocity, data.used, states.velocity_std)
    for size in (1000, 2**20):
        got = select_from_chunks(
            _chunks_of(data, options, size),
            sample_rate=states.sample_rate,
            library=DEFAULT_LIBRARY,
            velocity_scale=scale,
            ranges=ranges,
            shape=options["shape"],
        )
        assert got.terms == reference.terms, size
        assert got.path == reference.path, size
        for name, value in reference.shape.items():
            # a searched value is Brent's stopping point: two searches whose objectives
            # differ at rounding may stop anywhere within its tolerance, SEARCH_TOLERANCE
            # of the range in the search's own coordinate (log for v_s)
            shape_range = ranges[name]
            np.testing.assert_allclose(
                _to(got.shape[name], shape_range),
                _to(value, shape_range),
                rtol=0,
                atol=SEARCH_TOLERANCE * _span(shape_range),
                err_msg=f"{name} in the search coordinate, chunks of {size}",
            )
        document, expected = got.to_dict(), reference.to_dict()
        document["shape"] = expected["shape"]  # compared above
        _assert_same_document(document, expected, f"chunks of {size}", cv_atol=1e-10)


def test_selection_from_chunks_needs_every_search_range():
    def chunks():
        yield SelectionChunk(0, np.zeros(4), np.ones(4), np.zeros(4), np.ones(4, bool))

    with pytest.raises(InputError, match=r"needs a search range of x_db"):
        select_from_chunks(chunks, sample_rate=1.0, library=DEFAULT_LIBRARY, velocity_scale=None)
