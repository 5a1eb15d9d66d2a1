"""One result whatever the chunking (issue 13): every leaf of the JSON document.

The in-memory pipeline, the chunked engine at several chunk sizes, the threads engine and
Dask on a 2-worker LocalCluster run one record with the same (default) options; every
numeric leaf of their documents agrees to 1e-9 relative, every other leaf exactly.  The
leaves that legitimately differ are listed and asserted exactly: the engine's name, and
how the record was cut when it was cut in more than one piece.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from forcestate.estimation import States
from forcestate.fit.diagnostics import motion_frequency
from forcestate.pipeline import identify
from forcestate.stream import ArraySource, identify_stream

TERMS = "k1,b1,k3,f_f"
RTOL = 1e-9

ENGINE = {".options.engine"}
CUT = {".options.chunk_size", ".options.n_chunks"}  # the record read in several pieces
# the error analysis's test frequency: one definition, fit.diagnostics.motion_frequency
# (the streamed sums' rms_frequency; pipeline._analysis calls it on the states).
# Checked below: the streamed value is motion_frequency of the in-memory states.


@pytest.fixture(scope="module")
def client():
    pytest.importorskip("dask")
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None
    )
    with distributed.Client(cluster) as connected:
        yield connected
    cluster.close()


def leaves(document, path="") -> dict:
    """{path: value} of every leaf (lists element by element)."""
    if isinstance(document, dict):
        out = {}
        for key, value in document.items():
            out.update(leaves(value, f"{path}.{key}"))
        return out
    if isinstance(document, list):
        out = {}
        for k, value in enumerate(document):
            out.update(leaves(value, f"{path}[{k}]"))
        return out
    return {path: document}


def _numeric(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def differing_leaves(a: dict, b: dict) -> set[str]:
    """Paths whose leaves differ: numbers beyond rtol ``RTOL`` (NaN equals NaN), anything
    else when not equal; a path present on one side only differs."""
    la, lb = leaves(a), leaves(b)
    out = set(la) ^ set(lb)
    for path in set(la) & set(lb):
        x, y = la[path], lb[path]
        if _numeric(x) and _numeric(y):
            both_nan = math.isnan(x) and math.isnan(y)
            if not both_nan and not math.isclose(x, y, rel_tol=RTOL, abs_tol=0.0):
                out.add(path)
        elif x != y or type(x) is not type(y):
            out.add(path)
    return out


def assert_one_result(memory, streamed, err: str) -> None:
    """Every leaf equal but the listed ones; the test frequency also by its definition."""
    expected = set(ENGINE)
    if streamed.options["n_chunks"] != 1:
        expected |= CUT
    got = differing_leaves(memory.to_dict(), streamed.to_dict())
    assert got == expected, (err, sorted(got ^ expected))
    states, used = memory.states, memory.used
    np.testing.assert_allclose(
        streamed.analysis.test_frequency,
        motion_frequency(states.displacement, states.velocity, used),
        rtol=RTOL,
        atol=0,
        err_msg=f"{err}: test frequency [Hz], the one definition on the in-memory states",
    )


CASES = [("observer", "samples"), ("observer", "map"), ("smoother", "samples"),
         ("smoother", "map")]  # fmt: skip


@pytest.mark.parametrize(("estimator", "fit_on"), CASES)
def test_chunked_and_threads_documents_equal_the_in_memory_one(stream_recording, estimator, fit_on):
    common = {"mass": 0.9, "terms": TERMS, "estimator": estimator, "fit_on": fit_on}
    memory = identify(stream_recording, **common)  # defaults: gain restored on the smoother
    source = ArraySource.of_recording(stream_recording)
    for chunk_size in (17, 1000, 1 << 20):
        streamed = identify_stream(source, **common, chunk_size=chunk_size, cache_bytes=0)
        assert streamed.engine == "chunked"
        assert_one_result(memory, streamed, f"{estimator}/{fit_on}/chunks of {chunk_size}")
    if estimator == "observer":  # the smoother streams its chunks serially
        threads = identify_stream(source, **common, chunk_size=700, cache_bytes=1 << 30, workers=2)
        assert threads.engine == "threads"
        assert_one_result(memory, threads, f"{estimator}/{fit_on}/threads")
    if estimator == "smoother":
        assert memory.states.gain_restored and memory.options["band_gain"] is not None


def test_fitted_mass_documents_equal_the_in_memory_one(stream_recording):
    """``fit_mass`` with the defaults (smoother, gain restored) at two chunk sizes."""
    memory = identify(stream_recording, fit_mass=True, terms=TERMS)
    source = ArraySource.of_recording(stream_recording)
    for chunk_size in (333, 1 << 20):
        streamed = identify_stream(
            source, fit_mass=True, terms=TERMS, chunk_size=chunk_size, estimator="smoother"
        )
        assert_one_result(memory, streamed, f"fit_mass/chunks of {chunk_size}")


@pytest.mark.parametrize("estimator", ["observer", "smoother"])
def test_dask_document_equals_the_in_memory_one(client, stream_recording, estimator):
    """Dask on a 2-worker LocalCluster: the observer's chunks run as tasks, the smoother
    streams on the client (its engine then reads ``chunked``)."""
    from forcestate.stream.distributed import identify_dask

    common = {"mass": 0.9, "terms": TERMS, "estimator": estimator}
    memory = identify(stream_recording, **common)
    streamed = identify_dask(ArraySource.of_recording(stream_recording), **common, chunk_size=400)
    assert streamed.engine == ("dask" if estimator == "observer" else "chunked")
    assert streamed.options["n_chunks"] == 8
    assert_one_result(memory, streamed, f"dask {estimator}")


def test_leaf_comparison_sees_a_changed_leaf(stream_recording):
    """The comparison is not blind: one parameter moved by 1e-8 relative, a changed
    warning and an extra key are each reported."""
    memory = identify(stream_recording, mass=0.9, terms=TERMS, estimator="observer").to_dict()
    moved = {**memory, "parameters": {**memory["parameters"]}}
    k1 = dict(moved["parameters"]["k1"])
    k1["value"] *= 1.0 + 1e-8
    moved["parameters"]["k1"] = k1
    assert differing_leaves(memory, moved) == {".parameters.k1.value"}
    assert differing_leaves(memory, {**memory, "warnings": ["x"]}) != set()
    assert differing_leaves(memory, {**memory, "extra": 1}) == {".extra"}


def _odd_reflection_filtered(values, taps):
    """The whole record through the 5 taps, ends padded by numpy's odd reflection."""
    padded = np.pad(values, 2, mode="reflect", reflect_type="odd")
    return np.convolve(padded, taps, mode="valid")


@pytest.mark.parametrize("sizes", [(16, 16, 1), (17, 17, 17, 2), (50,), (16, 3)])
def test_restored_chunks_join_into_the_whole_record_restoration(sizes):
    """The streamed restoration (chunks last-to-first, two samples of context, a last
    chunk down to 1 sample) equals numpy's convolution of the odd-reflected whole record."""
    from forcestate.fit.consistency import BandGain, _taps, restore_states
    from forcestate.stream.smoother import RESTORED, restored_chunks

    rng = np.random.default_rng(7)
    n, fs = sum(sizes), 1000.0
    record = {name: rng.standard_normal(n) for name in RESTORED}
    gain = BandGain(2.0e-7, 300.0, 5, ("displacement",))
    bounds = np.cumsum((0, *sizes))
    chunks = tuple(zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True))
    pieces = ((i, {k: v[a:b].copy() for k, v in record.items()}) for i, (a, b) in
              reversed(list(enumerate(chunks))))  # fmt: skip
    out = {name: np.empty(n) for name in RESTORED}
    order = []
    for index, estimate in restored_chunks(pieces, chunks, gain, fs):
        order.append(index)
        for name in RESTORED:
            out[name][slice(*chunks[index])] = estimate[name]
    assert order == list(range(len(chunks)))[::-1]
    taps = _taps(gain, fs)
    whole = restore_states(States(*(record[k] for k in RESTORED), fs, "smoother"), gain)
    for name in RESTORED:
        np.testing.assert_allclose(
            out[name], _odd_reflection_filtered(record[name], taps), rtol=1e-12, atol=1e-12,
            err_msg=f"{name}: chunks {sizes} against numpy's convolution",
        )  # fmt: skip
        np.testing.assert_array_equal(
            out[name], getattr(whole, name), err_msg=f"{name}: against restore_states"
        )


def test_motion_frequency_of_a_sine_is_its_frequency():
    """sqrt(sum x'^2 / sum x^2) / 2 pi of x = sin(2 pi f t) over whole periods is f."""
    fs, f = 1000.0, 7.0
    t = np.arange(int(fs)) / fs  # 7 whole periods
    x, v = np.sin(2 * np.pi * f * t), 2 * np.pi * f * np.cos(2 * np.pi * f * t)
    used = np.ones(t.size, dtype=bool)
    used[:100] = False  # a used mask that keeps whole periods: samples 100.. are not whole
    np.testing.assert_allclose(
        motion_frequency(x, v, np.ones(t.size, bool)), f, rtol=1e-12, atol=0, err_msg="f [Hz]"
    )
    masked = motion_frequency(x, v, used)
    expected = np.sqrt(np.sum(v[100:] ** 2) / np.sum(x[100:] ** 2)) / (2 * np.pi)
    np.testing.assert_allclose(masked, expected, rtol=1e-12, atol=0, err_msg="masked f [Hz]")
    assert math.isnan(motion_frequency(np.zeros(10), np.ones(10), np.ones(10, bool)))


def test_segmented_design_frequency_is_one_definition(stream_recording, monkeypatch):
    """Past ``EXACT_SPECTRUM_LIMIT`` samples (lowered here to 1000, segments of 256) the
    observer's design frequency is the segment-averaged one in memory and streamed alike,
    the documents equal leaf by leaf, and the frequency is that of scipy's Welch spectrum
    with the same segments (boxcar, no overlap, mean removed)."""
    from scipy.signal import welch

    import forcestate.estimation.states as states_module

    monkeypatch.setattr(states_module, "EXACT_SPECTRUM_LIMIT", 1000)
    monkeypatch.setattr(states_module, "SPECTRUM_SEGMENT", 256)
    common = {"mass": 0.9, "terms": TERMS, "estimator": "observer"}
    memory = identify(stream_recording, **common)
    streamed = identify_stream(ArraySource.of_recording(stream_recording), **common, chunk_size=500)
    assert_one_result(memory, streamed, "segmented design frequency")
    n_used = stream_recording.n_samples // 256 * 256  # the whole segments
    freqs, density = welch(
        stream_recording.force[:n_used], stream_recording.sample_rate, window="boxcar", nperseg=256,
        noverlap=0, detrend="constant",
    )  # fmt: skip
    density[1:-1] /= 2.0  # scipy's one-sided doubling (all but DC and Nyquist)
    cumulative = np.cumsum(density) / density.sum()
    expected = freqs[np.searchsorted(cumulative, 0.99)]
    np.testing.assert_allclose(
        memory.options["test_frequency"], expected, rtol=1e-12, atol=0,
        err_msg="design frequency [Hz] against scipy.signal.welch",
    )  # fmt: skip
    whole = states_module.power_frequency(
        stream_recording.force, stream_recording.sample_rate, 0.99
    )
    assert memory.options["test_frequency"] != whole  # the segmented path ran


def test_design_warnings_and_options_without_friction_equal_the_in_memory_ones(stream_recording):
    """A displacement offset of 10 mm (a 1.7 mm motion) makes k1 and k3 nearly collinear:
    the correlation warning, and the options of a model without a sign term (its friction
    threshold fraction recorded as given), come out of every engine alike."""
    from forcestate.recording import Recording

    shifted = Recording.from_arrays(
        sample_rate=stream_recording.sample_rate,
        force=stream_recording.force,
        acceleration=stream_recording.acceleration,
        displacement=stream_recording.displacement + 0.01,
    )
    common = {"mass": 0.9, "terms": "k1,k3,b1", "estimator": "observer"}
    memory = identify(shifted, **common)
    assert any("k1 and k3 are correlated" in w for w in memory.warnings), memory.warnings
    for chunk_size in (17, 1000):
        streamed = identify_stream(
            ArraySource.of_recording(shifted), **common, chunk_size=chunk_size, cache_bytes=0
        )
        assert_one_result(memory, streamed, f"offset record, chunks of {chunk_size}")
