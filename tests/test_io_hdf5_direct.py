"""HDF5 spans read straight from the file (io.hdf5.direct_spans) against h5py's own
reads of the same datasets: every layout it takes, and the ones it leaves to h5py."""

from __future__ import annotations

import numpy as np
import pytest

h5py = pytest.importorskip("h5py")

from forcestate.io.hdf5 import direct_spans, hdf5_table, read_dataset  # noqa: E402

N = 10_007


def _values(dtype, seed=0):
    rng = np.random.default_rng(seed)
    return (rng.standard_normal(N) * 1000).astype(dtype)


@pytest.mark.parametrize(
    ("dtype", "chunks"),
    [("f8", None), ("f8", (1000,)), ("f8", (4096,)), ("f4", (333,)), ("i2", None), ("u4", (64,))],
)
def test_spans_equal_h5py(tmp_path, dtype, chunks):
    path = tmp_path / "r.h5"
    with h5py.File(path, "w") as handle:
        handle.create_dataset("x", data=_values(dtype), chunks=chunks)
    rng = np.random.default_rng(1)
    bounds = [(0, N), (0, 1), (N - 1, N), (999, 1001), (5, 5), *rng.integers(0, N, (40, 2))]
    with h5py.File(path, "r") as handle:
        dataset = handle["x"]
        spans = direct_spans(dataset)
        assert spans is not None, "a layout the direct reader takes"
        try:
            for lo, hi in bounds:
                lo, hi = sorted((int(lo), int(hi)))
                expected = np.asarray(dataset[lo:hi], dtype=float)
                found = spans.read(lo, hi)
                assert found.dtype == np.float64
                np.testing.assert_array_equal(found, expected, err_msg=f"span {lo}:{hi}")
            out = np.full(N + 5, np.nan)
            np.testing.assert_array_equal(
                spans.read(10, 20, out=out), dataset[10:20].astype(float), err_msg="into out"
            )
        finally:
            spans.close()
        np.testing.assert_array_equal(read_dataset(dataset), dataset[()].astype(float))


def test_layouts_left_to_h5py(tmp_path):
    path = tmp_path / "r.h5"
    values = _values("f8")
    with h5py.File(path, "w") as handle:
        handle.create_dataset("gzip", data=values, chunks=(1000,), compression="gzip")
        handle.create_dataset("shuffle", data=values, chunks=(1000,), shuffle=True)
        handle.create_dataset("big_endian", data=values.astype(">f8"))
        sparse = handle.create_dataset("sparse", shape=(N,), dtype="f8", chunks=(1000,))
        sparse[:10] = values[:10]  # the other chunks are never stored
        handle.create_dataset("empty", shape=(N,), dtype="f8")  # contiguous, not allocated
    with h5py.File(path, "r") as handle:
        for name in ("gzip", "shuffle", "big_endian", "sparse", "empty"):
            assert direct_spans(handle[name]) is None, name
            expected = np.asarray(handle[name][()], dtype=float)
            np.testing.assert_array_equal(read_dataset(handle[name]), expected, err_msg=name)


def test_user_block_left_to_h5py(tmp_path):
    path = tmp_path / "r.h5"
    with h5py.File(path, "w", userblock_size=512) as handle:
        handle.create_dataset("x", data=_values("f8"))
    with h5py.File(path, "r") as handle:
        assert direct_spans(handle["x"]) is None


def test_table_reads_the_datasets_as_h5py(tmp_path):
    path = tmp_path / "r.h5"
    with h5py.File(path, "w") as handle:
        handle.attrs["sample_rate"] = 1000.0
        handle.create_dataset("force", data=_values("f8", 2), chunks=(512,))
        handle.create_dataset("rig/displacement", data=_values("f4", 3))
    table = hdf5_table(path)
    with h5py.File(path, "r") as handle:
        for channel in table.channels:
            expected = handle[channel.name][()].astype(float)
            np.testing.assert_array_equal(channel.values, expected, err_msg=channel.name)


def test_spans_slice_and_pickle_like_the_dataset(tmp_path):
    import pickle

    path = tmp_path / "r.h5"
    with h5py.File(path, "w") as handle:
        handle.create_dataset("x", data=_values("f4"), chunks=(700,))
    with h5py.File(path, "r") as handle:
        dataset = handle["x"]
        spans = direct_spans(dataset)
        expected = dataset[()].astype(float)
    assert np.shape(spans) == (N,) and spans.dtype == np.float64 and len(spans) == N
    np.testing.assert_array_equal(spans[650:2100], expected[650:2100], err_msg="slice")
    np.testing.assert_array_equal(spans[(slice(-50, None),)], expected[-50:], err_msg="tuple")
    np.testing.assert_array_equal(spans[30:10], expected[30:10], err_msg="empty")
    with pytest.raises(TypeError, match="one slice without a step"):
        spans[::2]
    again = pickle.loads(pickle.dumps(spans))
    spans.close()
    np.testing.assert_array_equal(again[0:N], expected, err_msg="after pickling")
    dask_array = pytest.importorskip("dask.array")
    np.testing.assert_array_equal(
        dask_array.from_array(again, chunks=999).compute(scheduler="synchronous"),
        expected,
        err_msg="dask.array.from_array",
    )
    again.close()
