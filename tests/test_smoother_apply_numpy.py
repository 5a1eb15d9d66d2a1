"""The smoother's numpy recursions (estimation.smoother_scan) against a plain loop, against
the numba kernels they replace, and whole against chunked."""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from forcestate.estimation import smoother_apply, smoother_numba
from forcestate.estimation.smoother import design_smoother, run_smoother, smooth_chunks
from forcestate.estimation.smoother_scan import (
    block_poles,
    first_order_scan,
    modal_scan,
    scan_plan,
)

STATE_RTOL = 1e-12  # relative to the largest |state| of the run (rounding, not method error)


def _loop(lam, drive, start):
    """w_k = lam w_{k-1} + d_k, one sample at a time (the definition)."""
    out = np.empty(len(drive), dtype=np.result_type(drive, lam))
    w = start
    for k, d in enumerate(drive):
        w = lam * w + d
        out[k] = w
    return out


def _loop_modal(specs, drive, state):
    """w_k = B w_{k-1} + e_k with the dense block-diagonal B."""
    n = drive.shape[0]
    matrix = np.zeros((n, n))
    for start, block in specs:
        size = block.shape[0]
        matrix[start : start + size, start : start + size] = block
    out, w = np.empty_like(drive), np.array(state, dtype=float)
    for k in range(drive.shape[1]):
        w = matrix @ w + drive[:, k]
        out[:, k] = w
    return out


def _close(actual, desired, what):
    scale = np.max(np.abs(desired))
    np.testing.assert_allclose(
        actual, desired, rtol=0, atol=STATE_RTOL * scale, err_msg=f"{what}: states"
    )


@pytest.mark.parametrize(
    "lam",
    [
        0.0,
        0.05,
        -0.3,
        0.29,
        0.7,
        0.97,
        -0.999,
        1 - 1e-6,
        0.5 + 0.4j,
        0.99 * np.exp(0.3j),
        (1 - 1e-5) * np.exp(2.5j),
        0.1 * np.exp(-1j),
    ],
)
def test_scan_equals_the_loop(lam):
    rng = np.random.default_rng(1)
    drive = rng.standard_normal(5000)
    if isinstance(lam, complex):
        drive = drive + 1j * rng.standard_normal(5000)
    start = 3.0 if not isinstance(lam, complex) else 3.0 - 2.0j
    _close(first_order_scan(lam, drive, start), _loop(lam, drive, start), f"lam {lam}")


def test_scan_of_a_slow_pole_carries_the_state_across_every_block():
    """A pole at 1 - 1e-4 with a large start: the blocks' entering states are the answer."""
    lam, drive = 1 - 1e-4, np.zeros(200_000)
    out = first_order_scan(lam, drive, 1.0)
    np.testing.assert_allclose(
        out, lam ** np.arange(1, drive.size + 1), rtol=1e-11, atol=0, err_msg="free decay"
    )


def test_scan_of_empty_and_single_samples():
    assert first_order_scan(0.5, np.zeros(0), 1.0).size == 0
    np.testing.assert_allclose(
        first_order_scan(0.5, np.array([2.0]), 1.0), [2.5], rtol=1e-15, err_msg="one sample"
    )


def _coupled(radius, angle):
    a, b = radius * np.cos(angle), radius * np.sin(angle)
    return np.array([[a, b], [-b, a]])


@st.composite
def _stable_specs(draw):
    """Random modal matrices of 1x1 and 2x2 blocks, poles near 0, near 1 and between."""
    radii = st.one_of(
        st.floats(0.0, 0.3),
        st.floats(0.3, 0.999),
        st.floats(1e-7, 1e-3).map(lambda gap: 1.0 - gap),
    )
    specs, start = [], 0
    while start < 4:
        pair = start <= 2 and draw(st.booleans())
        radius = draw(radii)
        if pair:
            block = _coupled(radius, draw(st.floats(1e-3, np.pi - 1e-3)))
        else:
            block = np.array([[radius * draw(st.sampled_from([-1.0, 1.0]))]])
        specs.append((start, block))
        start += block.shape[0]
        if start >= 3 and draw(st.booleans()):
            break
    return specs


@settings(max_examples=60, deadline=None)
@given(specs=_stable_specs(), seed=st.integers(0, 2**32 - 1), length=st.integers(1, 3000))
def test_modal_scan_equals_the_loop_for_random_stable_blocks(specs, seed, length):
    rng = np.random.default_rng(seed)
    n = sum(block.shape[0] for _, block in specs)
    drive, state = rng.standard_normal((n, length)), 10 * rng.standard_normal(n)
    out = np.empty_like(drive)
    last = modal_scan(block_poles(specs), drive, state, out)
    expected = _loop_modal(specs, drive, state)
    _close(out, expected, f"specs {specs}")
    _close(last, expected[:, -1], "last state")


def test_a_general_2x2_block_runs_by_its_eigenvectors():
    specs = [(0, np.array([[0.9, 0.05], [-0.2, 0.8]])), (2, np.array([[0.5]]))]
    rng = np.random.default_rng(2)
    drive, state = rng.standard_normal((3, 2000)), rng.standard_normal(3)
    out = np.empty_like(drive)
    modal_scan(block_poles(specs), drive, state, out)
    _close(out, _loop_modal(specs, drive, state), "general 2x2")


@pytest.fixture(scope="module", params=["displacement", "velocity"])
def record(request):
    """Displacement and acceleration (bias state) or velocity and acceleration (drift)."""
    rng = np.random.default_rng(7)
    fs, n = 1000.0, 60_000
    t = np.arange(n) / fs
    parts = [(1e-3, 2 * np.pi * 3, 0.0), (4e-4, 2 * np.pi * 11, 0.4)]
    x = sum(c * np.sin(w * t + p) for c, w, p in parts)
    v = sum(c * w * np.cos(w * t + p) for c, w, p in parts)
    a = -sum(c * w**2 * np.sin(w * t + p) for c, w, p in parts)
    noise = {"displacement": 1e-6, "velocity": 1e-5, "acceleration": 1e-2}
    first = request.param
    channels = {
        first: (x if first == "displacement" else v) + noise[first] * rng.standard_normal(n),
        "acceleration": a + 0.05 + noise["acceleration"] * rng.standard_normal(n),
    }
    gains = design_smoother(
        fs,
        noise_std={name: noise[name] for name in channels},
        jerk_intensity=1e3,
        bias_frequency=0.3,
        drift_frequency=0.5,
        **channels,
    )
    return gains, channels


def _names(gains):
    return ("displacement", "velocity", "acceleration") + (("bias",) if gains.bias_state else ())


def _numba_states(gains, channels, monkeypatch):
    """run_smoother on the numba kernels (the reference)."""
    with monkeypatch.context() as patch:
        patch.setattr(smoother_apply, "NUMBA_SAMPLES", 1)
        return run_smoother(gains, **channels)


def test_run_smoother_numpy_equals_the_numba_kernels(record, monkeypatch):
    gains, channels = record
    assert not smoother_apply._uses_numba(60_000)
    new, old = run_smoother(gains, **channels), _numba_states(gains, channels, monkeypatch)
    for name in _names(gains):
        _close(new[name], old[name], name)


def test_run_modal_numpy_equals_the_numba_kernel(record):
    gains, _ = record
    specs = gains._modal["forward"]
    rng = np.random.default_rng(3)
    drive = rng.standard_normal((gains.n_states, 40_000))
    state = rng.standard_normal(gains.n_states)
    _close(
        smoother_apply._run_modal(specs, drive, state),
        smoother_numba.run_modal(specs, drive, state),
        "run_modal",
    )


def test_chunked_equals_whole_and_block_size_does_not_matter(record):
    gains, channels = record
    whole = run_smoother(gains, **channels)
    blocked = run_smoother(gains, **channels, block_size=777)
    n = channels["acceleration"].size
    edges = [0, 5_000, 5_001, 31_000, n]
    chunks = [{k: v[lo:hi] for k, v in channels.items()} for lo, hi in itertools.pairwise(edges)]
    pieces = dict(smooth_chunks(gains, chunks))
    for name in _names(gains):
        _close(blocked[name], whole[name], f"block_size {name}")
        joined = np.concatenate([pieces[i][name] for i in range(len(chunks))])
        _close(joined, whole[name], f"chunks {name}")


@pytest.mark.parametrize("keep_forward", [False, True])
def test_streamed_chunks_of_a_long_record_run_the_numba_kernels(record, monkeypatch, keep_forward):
    """From NUMBA_SAMPLES on (lowered here), smooth_chunks runs every chunk on the numba
    kernels, carrying both recursions' states across the chunk bounds: equal to the whole
    record on the numba kernels and to the numpy chunks."""
    gains, channels = record
    n = channels["acceleration"].size
    edges = [0, 5_000, 5_001, 31_000, n]
    chunks = [{k: v[lo:hi] for k, v in channels.items()} for lo, hi in itertools.pairwise(edges)]
    numpy_pieces = dict(smooth_chunks(gains, chunks, keep_forward=keep_forward))
    whole = _numba_states(gains, channels, monkeypatch)
    with monkeypatch.context() as patch:
        patch.setattr(smoother_apply, "NUMBA_SAMPLES", n)
        kernels = smoother_apply._chunk_kernels(gains, n)
        assert isinstance(kernels, smoother_apply._NumbaChunks)
        assert isinstance(smoother_apply._chunk_kernels(gains, n - 1), smoother_apply._NumpyChunks)
        streamed = dict(smooth_chunks(gains, chunks, keep_forward=keep_forward, record_samples=n))
    for name in _names(gains):
        joined = np.concatenate([streamed[i][name] for i in range(len(chunks))])
        _close(joined, whole[name], f"numba chunks against the numba record: {name}")
        by_numpy = np.concatenate([numpy_pieces[i][name] for i in range(len(chunks))])
        _close(joined, by_numpy, f"numba chunks against the numpy chunks: {name}")


def test_the_in_memory_smoother_does_not_load_its_numba_kernels():
    """run_smoother and the jerk search run numpy only: the numba kernels' module (and so
    their first dispatch) stays unloaded.  (numba itself may still come in through other
    modules, e.g. forcestate.signals.)"""
    import subprocess
    import sys

    code = (
        "import sys, numpy as np\n"
        "from forcestate.estimation.smoother import design_smoother, run_smoother\n"
        "rng = np.random.default_rng(0)\n"
        "x = np.cumsum(rng.standard_normal(20000)) * 1e-6\n"
        "a = rng.standard_normal(20000)\n"
        "g = design_smoother(1000.0, displacement=x, acceleration=a, bias_frequency=0.5)\n"
        "run_smoother(g, displacement=x, acceleration=a)\n"
        "print('forcestate.estimation.smoother_numba' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False", out.stdout + out.stderr


@pytest.mark.parametrize("lam", [0.7, 0.6357 - 0.2553j, 0.9968, -0.999, 0.99 * np.exp(0.3j)])
@pytest.mark.parametrize("limit", [5, 300, 4096, 20_000])
def test_plans_capped_to_the_run_equal_the_loop(lam, limit):
    """A plan capped to a short run (one block, or fewer powers than uncapped) scans the
    run, and any shorter one, as the loop does."""
    rng = np.random.default_rng(4)
    plan = scan_plan(lam, limit=limit)
    assert plan.length <= max(limit, 2), "the block is capped to the run"
    for size in (limit, limit - 3, 1):
        drive = rng.standard_normal(size)
        if isinstance(lam, complex):
            drive = drive + 1j * rng.standard_normal(size)
        start = 2.0 - 1.0j if isinstance(lam, complex) else 2.0
        _close(first_order_scan(plan, drive, start), _loop(lam, drive, start), f"{lam} {size}")


def test_short_run_modal_equals_the_loop(record):
    """The jerk search's short runs (a plan capped to the run) against the definition."""
    gains, _ = record
    rng = np.random.default_rng(5)
    for key in ("forward", "backward"):
        specs = gains._modal[key]
        for length in (1, 17, 300, 3000):
            drive = rng.standard_normal((gains.n_states, length))
            state = rng.standard_normal(gains.n_states)
            _close(
                smoother_apply._run_modal(specs, drive, state),
                _loop_modal(specs, drive, state),
                f"{key} {length}",
            )


def test_threaded_passes_are_bit_identical_to_one_thread(record, monkeypatch):
    """With a pool the modes and the products' column halves run concurrently: the same
    arithmetic on the same numbers, so the same bits."""
    gains, channels = record
    with monkeypatch.context() as patch:
        patch.setattr(smoother_apply, "THREADS", 1)
        one = run_smoother(gains, **channels)
    with monkeypatch.context() as patch:
        patch.setattr(smoother_apply, "THREADS", 2)
        patch.setattr(smoother_apply, "THREAD_SAMPLES", 1)
        two = run_smoother(gains, **channels)
    for name in _names(gains):
        np.testing.assert_array_equal(two[name], one[name], err_msg=f"{name}: threads")
