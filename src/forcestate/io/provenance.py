"""Provenance of results: which input files (by SHA-256) produced them.

A command that writes its inputs' digests into its JSON starts hashing them as soon as
it knows their paths (:func:`digests_in_background`): a background thread reads each
file and feeds :mod:`hashlib`, which releases the GIL on large buffers, while the
record is read and identified; :func:`sha256_of` then takes the digest instead of
reading the file again.  A file that changed (size, modification time, inode) or
vanished between the hash and the JSON is a one-line :class:`InputError`, as a file
that cannot be read is.
"""

from __future__ import annotations

import contextvars
import hashlib
import os
import threading
from contextlib import contextmanager
from pathlib import Path

from forcestate.errors import InputError

BLOCK_BYTES = 4 << 20  # one read and one hashlib update (GIL released) a block
CHANGED = "changed"  # a file whose identity moved while it was hashed
_PENDING = contextvars.ContextVar("forcestate_pending_digests", default=None)


def _identity(status: os.stat_result) -> tuple:
    """What tells that a file is the same file with the same bytes: device, inode,
    size and modification time [ns]."""
    return (status.st_dev, status.st_ino, status.st_size, status.st_mtime_ns)


def _cannot_read(path, exc: OSError) -> InputError:
    return InputError(f"cannot read file ({exc.strerror or exc})", source=str(path))


def _hash_open_file(stream, block_bytes: int, stop: threading.Event | None = None):
    """(hex digest, identity before, identity after) of an open binary file; None when
    ``stop`` was set before the end."""
    before = _identity(os.fstat(stream.fileno()))
    digest = hashlib.sha256()
    buffer = bytearray(block_bytes)
    view = memoryview(buffer)
    while True:
        if stop is not None and stop.is_set():
            return None
        count = stream.readinto(buffer)
        if not count:
            break
        digest.update(view[:count])
    return digest.hexdigest(), before, _identity(os.fstat(stream.fileno()))


def _hash_now(path, block_bytes: int = BLOCK_BYTES) -> str:
    """The digest of ``path`` read now, in this thread."""
    try:
        with open(path, "rb") as stream:
            digest, before, after = _hash_open_file(stream, block_bytes)
    except OSError as exc:
        raise _cannot_read(path, exc) from None
    if before != after:
        raise InputError("the file changed while its SHA-256 was computed", source=str(path))
    return digest


class BackgroundDigests:
    """SHA-256 digests of files computed one after the other in a daemon thread.

    Parameters
    ----------
    paths : sequence of str or Path
        The files (folders and missing paths are skipped: their records say so).
    block_bytes : int
        Bytes read and hashed at a time.
    """

    def __init__(self, paths, block_bytes: int = BLOCK_BYTES):
        self._paths = list(dict.fromkeys(os.path.realpath(p) for p in paths if os.path.isfile(p)))
        self._block_bytes = block_bytes
        self._results: dict = {}  # real path -> (digest, identity) or the OSError
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._work, name="forcestate-sha256", daemon=True)

    def start(self) -> BackgroundDigests:
        if self._paths:
            self._thread.start()
        return self

    def _work(self) -> None:
        for path in self._paths:
            try:
                with open(path, "rb") as stream:
                    found = _hash_open_file(stream, self._block_bytes, self._stop)
            except OSError as exc:
                self._results[path] = exc
                continue
            if found is None:
                return
            digest, before, after = found
            self._results[path] = (digest, before) if before == after else CHANGED

    def stop(self) -> None:
        """Stop hashing (between blocks) and wait for the thread (at most about 1 s)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)

    def take(self, path) -> str | None:
        """The digest of ``path`` once hashed (waits for it), None when it is not
        hashed here (not among the paths, or hashing was stopped).

        Raises
        ------
        InputError
            The file could not be read, vanished, or changed since it was hashed.
        """
        key = os.path.realpath(path)
        if key not in self._paths:
            return None
        if self._thread.is_alive():
            self._thread.join()  # interruptible: Ctrl-C raises KeyboardInterrupt here
        found = self._results.get(key)
        if isinstance(found, OSError):
            raise _cannot_read(path, found)
        if found is None:  # stopped before it was hashed
            return None
        if found is not CHANGED:
            digest, identity = found
            try:
                now = _identity(os.stat(path))
            except OSError as exc:
                raise _cannot_read(path, exc) from None
            if now == identity:
                return digest
        raise InputError(
            "the file changed during the run (size, modification time or inode); "
            "its SHA-256 would not describe the data read",
            source=str(path),
        )


@contextmanager
def digests_in_background(paths):
    """While inside, :func:`sha256_of` of any of ``paths`` takes the digest a background
    thread started on entry; on exit (an error or an interruption too) the thread stops."""
    pending = BackgroundDigests(paths).start()
    token = _PENDING.set(pending)
    try:
        yield pending
    finally:
        _PENDING.reset(token)
        pending.stop()


def sha256_of(path, chunk_bytes: int = BLOCK_BYTES) -> str:
    """Hex SHA-256 digest of a file's bytes (from :func:`digests_in_background` when
    it is hashing the file)."""
    pending = _PENDING.get()
    if pending is not None:
        digest = pending.take(path)
        if digest is not None:
            return digest
    return _hash_now(path, chunk_bytes)


def file_record(path, role: str | None = None) -> dict:
    """``{"path", "sha256", "bytes"[, "role"]}`` of an input file, for a result's JSON.

    Parameters
    ----------
    path : str or Path
        The input file.
    role : str, optional
        What the file was (``"data"``, ``"channel_map"``, ``"model"``).
    """
    path = Path(path)
    record = {"path": str(path), "sha256": sha256_of(path), "bytes": path.stat().st_size}
    if role:
        record["role"] = role
    return record
