"""Small pages for a run's arrays and release of file-mapped pages (forcestate.pages)."""

import numpy as np
import pytest

from forcestate.io.npzmap import mapped_npz
from forcestate.pages import _set_madvise_hugepage, release_pages, small_pages


@pytest.mark.skipif(_set_madvise_hugepage is None, reason="numpy without the huge-page switch")
def test_small_pages_turns_the_advice_off_and_restores_it(monkeypatch):
    monkeypatch.delenv("NUMPY_MADVISE_HUGEPAGE", raising=False)
    before = _set_madvise_hugepage(True)
    try:
        with small_pages():
            assert _set_madvise_hugepage(False) is False, "advice on inside the context"
            with small_pages():  # nested: restores the (off) setting it found
                pass
            assert _set_madvise_hugepage(False) is False, "nested exit turned the advice on"

        @small_pages()
        def inside():
            return _set_madvise_hugepage(False)

        assert inside() is False
        assert _set_madvise_hugepage(True) is True, "the setting was not restored on exit"
    finally:
        _set_madvise_hugepage(before)


@pytest.mark.skipif(_set_madvise_hugepage is None, reason="numpy without the huge-page switch")
def test_the_users_environment_setting_wins(monkeypatch):
    monkeypatch.setenv("NUMPY_MADVISE_HUGEPAGE", "1")
    before = _set_madvise_hugepage(True)
    try:
        with small_pages():
            assert _set_madvise_hugepage(True) is True, "overrode NUMPY_MADVISE_HUGEPAGE"
    finally:
        _set_madvise_hugepage(before)


def _resident_bytes() -> int:
    with open("/proc/self/statm") as handle:
        return int(handle.read().split()[1]) * 4096


def test_released_pages_leave_the_resident_set_and_read_back_unchanged(tmp_path):
    rng = np.random.default_rng(0)
    values = rng.standard_normal(4_000_000)  # 32 MB
    path = tmp_path / "record.npz"
    np.savez(path, force=values)
    mapped = mapped_npz(path)["force"]
    np.testing.assert_array_equal(mapped, values, err_msg="mapped member")  # now resident
    resident = _resident_bytes()
    assert release_pages(mapped)
    assert _resident_bytes() < resident - 16_000_000, "the member's pages stayed resident"
    np.testing.assert_array_equal(mapped, values, err_msg="values after the release")


def test_arrays_that_are_not_file_mappings_are_left_alone():
    values = np.arange(10.0)
    assert not release_pages(values)
    assert not release_pages(values[2:5])
    np.testing.assert_array_equal(values, np.arange(10.0), err_msg="plain array")
