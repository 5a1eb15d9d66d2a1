"""Input digests hashed in a background thread: the same SHA-256 as hashlib on the
file, the changed/vanished file refused in one line, the thread stopped on exit."""

from __future__ import annotations

import hashlib
import json
import os
import time

import numpy as np
import pytest

from forcestate.errors import InputError
from forcestate.io import provenance
from forcestate.io.provenance import BackgroundDigests, digests_in_background, sha256_of


def _random_file(path, n_bytes: int, seed: int = 0):
    path.write_bytes(np.random.default_rng(seed).bytes(n_bytes))
    return path


def test_background_digest_equals_hashlib(tmp_path, monkeypatch):
    files = [_random_file(tmp_path / f"f{k}.bin", size, k) for k, size in enumerate((0, 1, 5003))]
    expected = {p: hashlib.sha256(p.read_bytes()).hexdigest() for p in files}

    def refuse(*args, **kwargs):
        raise AssertionError("read again in the main thread")

    with digests_in_background(files):
        monkeypatch.setattr(provenance, "_hash_now", refuse)
        found = {p: sha256_of(p) for p in files}
    assert found == expected
    monkeypatch.undo()
    assert {p: sha256_of(p) for p in files} == expected  # outside: hashed now, same digest


def test_background_digest_in_small_blocks_and_through_a_link(tmp_path):
    path = _random_file(tmp_path / "big.bin", 1_000_003)
    link = tmp_path / "link.bin"
    link.symlink_to(path)
    digests = BackgroundDigests([link], block_bytes=4099).start()
    try:
        assert digests.take(path) == hashlib.sha256(path.read_bytes()).hexdigest()
    finally:
        digests.stop()
    assert digests.take(tmp_path / "other.bin") is None  # not hashed here


def test_file_changed_after_its_hash_is_refused(tmp_path):
    path = _random_file(tmp_path / "rec.bin", 10_000)
    with digests_in_background([path]) as pending:
        pending.take(path)  # hashed
        with open(path, "ab") as stream:
            stream.write(b"more")
        with pytest.raises(InputError, match=r"rec\.bin.*changed during the run") as caught:
            sha256_of(path)
    assert "\n" not in str(caught.value)


def test_file_vanished_after_its_hash_is_refused(tmp_path):
    path = _random_file(tmp_path / "rec.bin", 10_000)
    with digests_in_background([path]) as pending:
        pending.take(path)
        os.remove(path)
        with pytest.raises(InputError, match=r"rec\.bin.*cannot read file"):
            sha256_of(path)


_SHA256 = hashlib.sha256


class _SlowSha256:
    """hashlib.sha256 taking 1 ms a block: the thread cannot finish before it is stopped,
    however the scheduler shares the GIL (the test failed once when it could)."""

    blocks = 0  # hashed by any instance

    def __init__(self):
        self._digest = _SHA256()

    def update(self, data):
        time.sleep(1e-3)
        self._digest.update(data)
        type(self).blocks += 1

    def hexdigest(self):
        return self._digest.hexdigest()


def test_thread_stops_when_the_block_ends(tmp_path, monkeypatch):
    path = _random_file(tmp_path / "rec.bin", 4_000_000)
    monkeypatch.setattr(provenance.hashlib, "sha256", _SlowSha256)
    digests = BackgroundDigests([path], block_bytes=16)  # 250000 blocks of 1 ms: running
    digests.start()
    deadline = time.monotonic() + 10.0
    while _SlowSha256.blocks == 0 and time.monotonic() < deadline:  # hashing has begun
        time.sleep(1e-3)
    digests.stop()
    assert not digests._thread.is_alive()
    assert 0 < _SlowSha256.blocks < 250_000
    assert digests.take(path) is None  # stopped before the end: not a digest


def test_identify_json_inputs_hash_in_the_background(tmp_path):
    from forcestate.cli import main
    from safety_support import columns

    data = tmp_path / "rec.npz"
    np.savez(data, **columns())
    out = tmp_path / "r.json"
    argv = ["identify", str(data), "--mass", "1", "--terms", "k1,b1", "--json", str(out)]
    assert main([*argv, "--quiet"]) == 0
    inputs = json.loads(out.read_text())["inputs"]
    assert inputs == [
        {
            "path": str(data),
            "sha256": hashlib.sha256(data.read_bytes()).hexdigest(),
            "bytes": data.stat().st_size,
            "role": "data",
        }
    ]


def test_record_changed_during_identify_is_one_line_and_writes_nothing(
    tmp_path, monkeypatch, capsys
):
    from forcestate import cli_identify
    from forcestate.cli import main
    from safety_support import columns

    data = tmp_path / "rec.npz"
    np.savez(data, **columns())
    out = tmp_path / "r.json"
    identify = cli_identify._identify_in_memory

    def identify_then_touch(args, recording):
        result = identify(args, recording)
        with open(data, "ab") as stream:  # another program appends to the record
            stream.write(b"late samples")
        return result

    monkeypatch.setattr(cli_identify, "_identify_in_memory", identify_then_touch)
    argv = ["identify", str(data), "--mass", "1", "--terms", "k1,b1", "--json", str(out)]
    assert main([*argv, "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "rec.npz" in err[0] and "changed during the run" in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec.npz"], "an output was written"
