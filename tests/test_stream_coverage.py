"""The fit-coverage and observer damping-bias warnings are the same whatever the engine.

:func:`forcestate.fit.diagnostics.coverage_warnings` (too few rows per fitted quantity, a
friction floor keeping little of the record, a map whose fitted cells hold few samples)
and :func:`forcestate.estimation.observer_noise.moment_warnings` (the observer's shared
noise biasing the damping) are given by the in-memory pipeline from its arrays and by the
streamed engines (chunks, threads, Dask) from their merged per-chunk sums.
"""

from __future__ import annotations

import numpy as np
import pytest

from forcestate.estimation.observer_noise import StateMoments
from forcestate.pipeline import identify
from forcestate.recording import Recording
from forcestate.stream import identify_arrays

TERMS = "k1,b1,k3,f_f"
FEW_ROWS = "the fit rests on"
FLOOR = "the friction velocity floor"
HOLES = "the fit on the map uses"
BIAS = "observer velocity carries"

CASES = {
    "floor": ({"sign_velocity_fraction": 0.8}, (FLOOR,)),
    "few-samples": ({"sign_velocity_fraction": 0.95}, (FEW_ROWS, FLOOR)),
    "holes": ({"fit_on": "map", "map_bins": (200, 200)}, (HOLES,)),
    "few-cells": ({"fit_on": "map", "map_bins": (3, 3)}, (FEW_ROWS,)),
}
ENGINES = {"chunked": (1000, 0), "chunks-17": (17, 0), "threads": (700, 1 << 30)}


def _streamed(rec, **options):
    arrays = (rec.force, rec.acceleration, rec.displacement)
    return identify_arrays(*arrays, sample_rate=rec.sample_rate, **options)


@pytest.mark.parametrize("engine", sorted(ENGINES))
@pytest.mark.parametrize("estimator", ["observer", "smoother"])
@pytest.mark.parametrize("case", sorted(CASES))
def test_coverage_warnings_equal_in_memory(stream_recording, case, estimator, engine):
    options, expected = CASES[case]
    if engine == "chunks-17" and options.get("fit_on") == "map":
        pytest.skip("a 200 x 200 map in 17-sample chunks: slow, the 1000-sample chunks cover it")
    chunk_size, cache_bytes = ENGINES[engine]
    if estimator == "smoother" and engine == "threads":
        pytest.skip("the smoother has no threaded engine")
    memory = identify(stream_recording, mass=0.9, terms=TERMS, estimator=estimator, **options)
    for start in expected:
        assert any(w.startswith(start) for w in memory.warnings), (start, memory.warnings)
    streamed = _streamed(
        stream_recording,
        mass=0.9,
        terms=TERMS,
        estimator=estimator,
        chunk_size=chunk_size,
        cache_bytes=cache_bytes,
        **options,
    )
    assert list(streamed.warnings) == list(memory.warnings)
    assert streamed.to_dict()["warnings"] == memory.to_dict()["warnings"]


def test_no_coverage_warning_on_an_ordinary_fit(stream_recording):
    memory = identify(stream_recording, mass=0.9, terms=TERMS, estimator="observer")
    streamed = _streamed(stream_recording, mass=0.9, terms=TERMS, chunk_size=1000)
    for result in (memory, streamed):
        found = [w for w in result.warnings if w.startswith((FEW_ROWS, FLOOR, HOLES))]
        assert not found, found


# ------------------------------------------------------------------ observer damping bias
FS = 2000.0


def _spring_damper(noise_fraction, seconds=30.0, seed=0):
    """A 2 Hz sine on k = 1e5 N/m, b = 5 N s/m, M = 1 kg at 2 kHz, white noise of
    ``noise_fraction`` of its RMS on the displacement (tests/test_observer_noise.py)."""
    t = np.arange(int(seconds * FS)) / FS
    w = 2 * np.pi * 2.0
    x, v, a = 5e-4 * np.sin(w * t), 5e-4 * w * np.cos(w * t), -5e-4 * w**2 * np.sin(w * t)
    force = a + 1e5 * x + 5.0 * v
    noisy = x + noise_fraction * np.sqrt(np.mean(x**2)) * np.random.default_rng(
        seed
    ).standard_normal(x.size)
    return Recording.from_arrays(sample_rate=FS, force=force, displacement=noisy, acceleration=a)


@pytest.mark.parametrize("fit_mass", [False, True], ids=["given-mass", "fitted-mass"])
def test_damping_bias_warning_equal_in_memory(fit_mass):
    rec = _spring_damper(0.004)
    mass = {"fit_mass": True} if fit_mass else {"mass": 1.0}
    memory = identify(rec, terms="k1,b1", estimator="observer", **mass)
    assert any(w.startswith(BIAS) for w in memory.warnings), memory.warnings
    assert any(w.startswith(BIAS) for w in memory.states.warnings)
    for chunk_size, cache_bytes in ((4096, 0), (7001, 1 << 30), (1 << 18, 1 << 30)):
        streamed = _streamed(
            rec, terms="k1,b1", chunk_size=chunk_size, cache_bytes=cache_bytes, **mass
        )
        assert list(streamed.warnings) == list(memory.warnings), chunk_size
        assert streamed.states.warnings == memory.states.warnings, chunk_size
        assert (
            streamed.to_dict()["estimation"]["warnings"]
            == memory.to_dict()["estimation"]["warnings"]
        )


def test_damping_bias_warning_on_dask():
    pytest.importorskip("dask")
    distributed = pytest.importorskip("distributed")
    from forcestate.stream import ArraySource
    from forcestate.stream.distributed import identify_dask

    rec = _spring_damper(0.004, seconds=10.0)
    memory = identify(rec, mass=1.0, terms="k1,b1", estimator="observer")
    assert any(w.startswith(BIAS) for w in memory.warnings), memory.warnings
    source = ArraySource(rec.sample_rate, rec.force, rec.acceleration, rec.displacement)
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None
    )
    with cluster, distributed.Client(cluster):
        result = identify_dask(source, mass=1.0, terms="k1,b1", chunk_size=3000)
    assert list(result.warnings) == list(memory.warnings)


def test_no_damping_bias_warning_on_a_clean_record():
    rec = _spring_damper(0.0, seconds=10.0)
    streamed = _streamed(rec, mass=1.0, terms="k1,b1", chunk_size=4096)
    assert not [w for w in streamed.warnings if w.startswith(BIAS)]


def test_merged_moments_equal_the_whole_record():
    rng = np.random.default_rng(1)
    rows = rng.standard_normal((3, 1000)) * [[1e-3], [1e-1], [1e2]] + [[5e-3], [0.0], [40.0]]
    whole = StateMoments.of(*rows)
    merged = StateMoments.of(*rows[:, :0])
    for lo, hi in ((0, 1), (1, 17), (17, 600), (600, 1000)):
        merged = merged.merged(StateMoments.of(*rows[:, lo:hi]))
    assert merged.count == whole.count
    np.testing.assert_allclose(merged.mean, whole.mean, rtol=1e-12, err_msg="means")
    np.testing.assert_allclose(merged.centred, whole.centred, rtol=1e-10, err_msg="centred sums")
