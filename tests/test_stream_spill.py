"""The streamed smoother's term-selection rows spilled to a temporary file
(:func:`forcestate.stream.autoselect._smoother_pieces`): read back in record order bit
for bit what the smoother gave, the file gone afterwards (also after an error), and a
full temporary directory a one-line InputError naming it and the bytes needed.
"""

from __future__ import annotations

import errno
import os
from collections import namedtuple
from pathlib import Path

import numpy as np
import pytest

from forcestate.errors import InputError
from forcestate.stream import ArraySource, autoselect
from forcestate.stream.autoselect import SPILL_SAMPLE_BYTES, _smoother_pieces, library_of
from forcestate.stream.chunked import plan_identification
from forcestate.stream.smoother import smoothed_chunks

SHAPE = {"x_db": 1e-4, "v_s": 0.01}


def _plan(recording, chunk_size):
    rec = recording
    source = ArraySource(rec.sample_rate, rec.force, rec.acceleration, rec.displacement)
    plan = plan_identification(
        source,
        mass=0.9,
        terms=library_of(),
        shape=SHAPE,
        chunk_size=chunk_size,
        estimator="smoother",
    )
    return source, plan


def _kept(source, plan):
    """The rows as the selection kept them before the spill: in memory, record order."""
    kept = {}
    for index, states, ft, _, _, acceleration in smoothed_chunks(source, plan):
        kept[index] = (plan.chunks[index][0], states[:, 0], states[:, 1], acceleration, ft)
    return [kept[index] for index in sorted(kept)]


def _open_in(directory: Path) -> list[str]:
    """Targets of this process's open file descriptors inside ``directory``."""
    targets = []
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:  # closed meanwhile (the listing's own descriptor)
            continue
        if target.startswith(str(directory)):
            targets.append(target)
    return targets


needs_proc = pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="needs /proc")


@pytest.mark.parametrize("chunk_size", [17, 1000, 1 << 20])
def test_spilled_pieces_equal_the_kept_ones_bitwise(stream_recording, tmp_path, chunk_size):
    source, plan = _plan(stream_recording, chunk_size)
    kept = _kept(source, plan)
    assert len(kept) == len(plan.chunks)
    with _smoother_pieces(source, plan, tmp_path) as pieces:
        for _ in range(2):  # the selection reads them several times
            spilled = list(pieces())
            assert len(spilled) == len(kept)
            for got, want in zip(spilled, kept, strict=True):
                assert got[0] == want[0]
                for a, b in zip(got[1:], want[1:], strict=True):
                    assert a.dtype == b.dtype == np.float64
                    assert a.tobytes() == b.tobytes(), f"chunk at sample {want[0]}"
    assert list(tmp_path.iterdir()) == []


@needs_proc
def test_spill_file_is_gone_afterwards(stream_recording, tmp_path):
    source, plan = _plan(stream_recording, 17)
    with _smoother_pieces(source, plan, tmp_path) as pieces:
        next(iter(pieces()))
        assert len(_open_in(tmp_path)) == 1  # the check sees the open file
    assert _open_in(tmp_path) == []
    assert list(tmp_path.iterdir()) == []


@needs_proc
def test_spill_file_is_gone_after_an_error_while_reading(stream_recording, tmp_path):
    source, plan = _plan(stream_recording, 17)
    with pytest.raises(RuntimeError, match="mid-way"):
        with _smoother_pieces(source, plan, tmp_path) as pieces:
            for count, _ in enumerate(pieces()):
                if count == 3:
                    raise RuntimeError("mid-way")
    assert _open_in(tmp_path) == []
    assert list(tmp_path.iterdir()) == []


@needs_proc
def test_spill_file_is_gone_after_an_error_while_spilling(stream_recording, tmp_path, monkeypatch):
    import forcestate.stream.smoother as smoother

    source, plan = _plan(stream_recording, 17)
    real = smoother.smoothed_chunks

    def failing(source, plan):
        for count, chunk in enumerate(real(source, plan)):
            if count == 5:
                assert len(_open_in(tmp_path)) == 1
                raise InputError("the record contains non-finite values (NaN or inf)")
            yield chunk

    monkeypatch.setattr(smoother, "smoothed_chunks", failing)
    with pytest.raises(InputError, match="non-finite"):
        with _smoother_pieces(source, plan, tmp_path):
            pass
    assert _open_in(tmp_path) == []


def test_full_disk_is_a_one_line_input_error(stream_recording, tmp_path, monkeypatch):
    source, plan = _plan(stream_recording, 1000)
    needed = SPILL_SAMPLE_BYTES * plan.n_samples

    def full(spill, values, offset):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(autoselect, "_write_at", full)
    with pytest.raises(InputError) as caught:
        with _smoother_pieces(source, plan, tmp_path):
            pass
    message = str(caught.value)
    assert "\n" not in message
    assert str(tmp_path) in message and f"{needed} bytes" in message
    assert "No space left on device" in message


def test_too_little_free_space_is_refused_before_smoothing(stream_recording, tmp_path, monkeypatch):
    import forcestate.stream.smoother as smoother

    source, plan = _plan(stream_recording, 1000)
    needed = SPILL_SAMPLE_BYTES * plan.n_samples
    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(autoselect.shutil, "disk_usage", lambda path: usage(1, 1, needed - 1))

    def never(source, plan):
        raise AssertionError("smoothed before the free space was checked")

    monkeypatch.setattr(smoother, "smoothed_chunks", never)
    with pytest.raises(InputError, match=f"{needed} bytes") as caught:
        with _smoother_pieces(source, plan, tmp_path):
            pass
    assert str(tmp_path) in str(caught.value) and "\n" not in str(caught.value)


def test_missing_temporary_directory_is_an_input_error(stream_recording, tmp_path):
    source, plan = _plan(stream_recording, 1000)
    missing = tmp_path / "absent"
    with pytest.raises(InputError, match="absent"):
        with _smoother_pieces(source, plan, missing):
            pass
