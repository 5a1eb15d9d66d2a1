"""Safe outputs: one transaction per run, atomic files, never a device replaced.

Outside a transaction :func:`atomic_write_bytes` writes a temporary file next to
the target and renames it.  Inside ``with OutputTransaction(...)`` every write is
staged under a temporary name and all of them are renamed together when the block
ends without an exception; an error or an interruption removes the temporaries and
leaves every earlier file as it was.  ``-`` means standard output.  A path that is
not a regular file (a device, FIFO, socket or a link to one) is never replaced.
"""

from __future__ import annotations

import contextvars
import csv
import io
import json
import os
import re
import signal
import stat
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np

from forcestate.errors import InputError

STDOUT = "-"
_ACTIVE = contextvars.ContextVar("forcestate_output_transaction", default=None)


def _umask_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


_DESCRIPTORS = re.compile(
    r"^/(proc/[^/]+/fd|dev/fd|proc/[^/]+/task/[^/]+/fd)/|^/dev/std(in|out|err)$"
)


def _names_a_descriptor(path: Path) -> bool:
    """The path, or a link on its way, is a /proc/*/fd or /dev/fd entry (an open file)."""
    current = Path(os.path.abspath(path))
    for _ in range(40):
        if _DESCRIPTORS.match(str(current)):
            return True
        if not current.is_symlink():
            return False
        current = Path(os.path.abspath(current.parent / os.readlink(current)))
    return True  # a loop of links


def check_output_path(path, *, folder: bool = False, what: str = "output") -> Path:
    """Refuse an output path that cannot or must not be written; return the path to write.

    Parameters
    ----------
    path : str or Path
        The path the user gave (``-`` is standard output, for files only).
    folder : bool
        True for an output folder (``--plots``, ``demo --out``), created when missing.
    what : str
        The option, for the message (``--json``).

    Returns
    -------
    Path
        The path to write: a link to a regular file is followed.

    Raises
    ------
    InputError
        Parent missing, a folder where a file is meant (or the reverse), a device,
        FIFO or socket (or a link to one), a dangling link, a folder not writable.
    """
    text = str(path)
    if text == STDOUT:
        if folder:
            raise InputError(f"{what} needs a folder, not '-' (standard output)")
        return Path(STDOUT)
    if not text.strip():
        raise InputError(f"{what} is an empty path")
    path = Path(text)
    source = f"{what} {text}"
    if _names_a_descriptor(path):
        raise InputError(
            "names an open file descriptor (/proc/*/fd, /dev/fd, /dev/stdout); "
            "give '-' for standard output",
            source=source,
        )
    if path.is_symlink() or path.exists():
        try:
            mode = os.stat(path).st_mode  # through any link: what would be written into
        except FileNotFoundError:
            raise InputError(
                "is a dangling symbolic link; refusing to write", source=source
            ) from None
        if folder and not stat.S_ISDIR(mode):
            raise InputError("exists and is not a folder", source=source)
        if not folder and stat.S_ISDIR(mode):
            raise InputError("is a folder; give a file name", source=source)
        if not folder and not stat.S_ISREG(mode):
            raise InputError(
                "is not a regular file (a device, FIFO or socket); refusing to replace it "
                "(give a file name, or '-' for standard output)",
                source=source,
            )
        if path.is_symlink():  # a link to a regular file (or folder): write through it
            path = Path(os.path.realpath(path))
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"output folder '{parent}' does not exist", source=source)
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"output folder '{parent}' is not writable", source=source)
    return path


def _same_file(a: Path, b) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.realpath(a) == os.path.realpath(b)


class OutputTransaction:
    """All outputs of one run: staged under temporary names, renamed together at the end.

    Parameters
    ----------
    files : dict of str to path
        Output files by option (``{"--json": "r.json"}``); None values are skipped.
    folders : dict of str to path
        Output folders by option (created at commit when missing).
    inputs : iterable of path
        Files the run reads: an output that is one of them is refused.
    """

    def __init__(self, files=None, folders=None, inputs=()):
        self.targets = {}
        seen = {}
        for folder, entries in ((False, files or {}), (True, folders or {})):
            for what, given in entries.items():
                if given is None:
                    continue
                path = check_output_path(given, folder=folder, what=what)
                key = str(path) if str(path) == STDOUT else os.path.realpath(path)
                if key in seen:
                    raise InputError(f"{what} and {seen[key]} name the same output '{given}'")
                seen[key] = what
                for source in inputs:
                    if source and str(path) != STDOUT and Path(source).exists():
                        if path.exists() and _same_file(path, source):
                            raise InputError(f"{what} '{given}' is also an input of the run")
                self.targets[what] = path
        self._staged = []  # (temporary, final)
        self._stdout = []
        self._folders = []
        self._token = None

    def path(self, what: str) -> Path | None:
        """The checked path of an output option (links followed), or None."""
        return self.targets.get(what)

    def ensure_folder(self, folder) -> Path:
        """Note a folder to create at commit (files staged into it wait next to it)."""
        folder = Path(folder)
        if not folder.is_dir() and folder not in self._folders:
            self._folders.append(folder)
        return folder

    def _staging_folder(self, folder: Path) -> Path:
        while not folder.is_dir():  # a folder made at commit: stage next to it
            folder = folder.parent
        return folder

    def stage(self, path, data: bytes) -> Path:
        """Write ``data`` under a temporary name, to be renamed to ``path`` at commit."""
        path = Path(path)
        if str(path) == STDOUT:
            self._stdout.append(data)
            return path
        path = check_output_path(path, what="output") if path.parent.is_dir() else path
        folder = path.parent if str(path.parent) else Path(".")
        if not folder.is_dir() and folder not in self._folders:
            raise InputError(f"output folder '{folder}' does not exist", source=str(path))
        _write_temporary(
            self._staging_folder(folder), path, data, lambda name: self._staged.append((name, path))
        )
        return path

    def commit(self) -> None:
        """Create the noted folders and rename every staged file, signals held off."""
        held = _hold_signals()
        try:
            for folder in self._folders:
                folder.mkdir(parents=True, exist_ok=True)
            for temporary, final in self._staged:
                _rename(temporary, final)
            self._staged = []
            for data in self._stdout:
                _to_stdout(data)
            self._stdout = []
        finally:
            self.rollback()  # before a held signal is sent again (its handler may raise)
            _release_signals(held)

    def rollback(self) -> None:
        """Remove every staged temporary file; the targets stay as they were."""
        for temporary, _ in self._staged:
            Path(temporary).unlink(missing_ok=True)
        self._staged, self._stdout = [], []

    def __enter__(self) -> OutputTransaction:
        self._token = _ACTIVE.set(self)
        return self

    def __exit__(self, kind, value, traceback) -> None:
        _ACTIVE.reset(self._token)
        if kind is None:
            self.commit()
        else:
            self.rollback()


_HELD = (signal.SIGINT, signal.SIGTERM)


def _hold_signals():
    """Hold SIGINT and SIGTERM off until :func:`_release_signals`.

    Blocking them in the main thread is not enough: the kernel then hands a signal to
    another thread (BLAS, Arrow and numba keep some), and Python still runs the handler in
    the main thread at its next bytecode.  So the handlers are replaced by ones that only
    note the signal, which :func:`_release_signals` sends again once the real handlers are
    back.
    """
    if threading.current_thread() is not threading.main_thread():
        return None
    pending = []
    handlers = {signum: signal.signal(signum, lambda n, _: pending.append(n)) for signum in _HELD}
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, set(_HELD))
    return mask, handlers, pending


def _release_signals(held) -> None:
    if held is None:
        return
    mask, handlers, pending = held
    signal.pthread_sigmask(signal.SIG_SETMASK, mask)  # a blocked one is noted now
    for signum, handler in handlers.items():
        signal.signal(signum, handler)
    for signum in dict.fromkeys(pending):  # the real handler runs now (and may raise)
        signal.raise_signal(signum)


def _write_temporary(folder: Path, path: Path, data: bytes, register) -> str:
    """Write ``data`` to a new temporary file in ``folder``; ``register(name)`` is called
    with signals held, so an interruption can never leave an unregistered temporary."""
    held = _hold_signals()
    try:
        handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
        register(temporary)
    except OSError as exc:
        raise InputError(f"cannot write ({exc.strerror or exc})", source=str(path)) from None
    finally:
        _release_signals(held)
    try:
        with os.fdopen(handle, "wb") as stream:
            stream.write(data)
            stream.flush()
            os.fsync(stream.fileno())
        os.chmod(temporary, _umask_mode())  # mkstemp makes it owner-only
    except OSError as exc:
        Path(temporary).unlink(missing_ok=True)
        raise InputError(f"cannot write ({exc.strerror or exc})", source=str(path)) from None
    return temporary


def _rename(temporary: str, final: Path) -> None:
    try:
        os.replace(temporary, final)
    except OSError as exc:
        Path(temporary).unlink(missing_ok=True)
        raise InputError(f"cannot write ({exc.strerror or exc})", source=str(final)) from None


def _to_stdout(data: bytes) -> None:
    sys.stdout.flush()
    buffer = getattr(sys.stdout, "buffer", None)
    if buffer is None:
        sys.stdout.write(data.decode("utf-8", errors="replace"))
    else:
        buffer.write(data)
    sys.stdout.flush()


def ensure_folder(folder) -> Path:
    """Create an output folder now, or at commit when a transaction is running."""
    transaction = _ACTIVE.get()
    if transaction is not None:
        return transaction.ensure_folder(folder)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def atomic_write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` whole or not at all (staged in a running transaction).

    ``-`` writes to standard output; a device, FIFO or a link to one is refused.
    """
    transaction = _ACTIVE.get()
    if transaction is not None:
        return transaction.stage(path, data)
    if str(path) == STDOUT:
        _to_stdout(data)
        return Path(STDOUT)
    path = check_output_path(path)
    made = []
    try:
        temporary = _write_temporary(path.parent if str(path.parent) else Path("."), path, data,
                                     made.append)  # fmt: skip
        _rename(temporary, path)
    except BaseException:
        for name in made:
            Path(name).unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (np.floating, float)):
        value = float(value)
        return value if np.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def write_json(path, data: dict) -> Path:
    """Write ``data`` as indented JSON atomically (NaN and inf become null)."""
    return atomic_write_text(path, json.dumps(_jsonable(data), indent=2, allow_nan=False) + "\n")


def write_csv_rows(path, header, rows) -> Path:
    """Write a header and rows as CSV atomically."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    for row in rows:
        writer.writerow([repr(float(v)) if isinstance(v, (float, np.floating)) else v for v in row])
    return atomic_write_text(path, buffer.getvalue())
