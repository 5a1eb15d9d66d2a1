"""One bounded reader for every file a user names: regular files only, sizes capped.

Data files, model JSON, channel-map TOML and ``simulate --input`` are all opened
through :func:`check_input_file`: a device, FIFO, socket or folder (or a link to
one) is refused with one line instead of being read until the memory is gone.
JSON and TOML are also capped in size (:data:`JSON_LIMIT_BYTES`,
:data:`TOML_LIMIT_BYTES`).
"""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

from forcestate.errors import InputError

JSON_LIMIT_BYTES = 64 << 20  # a model JSON is a few kB; its map rows at most a few MB
TOML_LIMIT_BYTES = 1 << 20  # a channel map is a few hundred bytes


def check_input_file(path, *, what: str = "file") -> Path:
    """The path of an existing regular file (links followed), else an InputError.

    Parameters
    ----------
    path : str or Path
        The file the user named.
    what : str
        What it is, for the message (``model``, ``channel map``).

    Returns
    -------
    Path
    """
    source = str(path)
    if not source.strip():
        raise InputError(f"{what}: an empty path")
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise InputError(f"{what} not found (file not found)", source=source) from None
    except OSError as exc:
        raise InputError(f"cannot open {what} ({exc.strerror or exc})", source=source) from None
    if stat.S_ISDIR(mode):
        raise InputError(f"is a folder, not a {what}", source=source)
    if not stat.S_ISREG(mode):
        raise InputError(
            f"is not a regular file (a device, FIFO or socket); give a {what} on disk",
            source=source,
        )
    return Path(path)


def read_bounded_bytes(path, limit: int, *, what: str = "file") -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes.

    Parameters
    ----------
    path : str or Path
        The file.
    limit : int
        Largest size accepted [bytes].
    what : str
        What it is, for the message.

    Returns
    -------
    bytes
    """
    path = check_input_file(path, what=what)
    source = str(path)
    try:
        with open(path, "rb") as stream:
            data = stream.read(limit + 1)
    except OSError as exc:
        raise InputError(f"cannot read {what} ({exc.strerror or exc})", source=source) from None
    if len(data) > limit:
        raise InputError(
            f"{what} is larger than {limit / 2**20:.3g} MiB; not a {what}?", source=source
        )
    return data


def _text(data: bytes, source: str, what: str) -> str:
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InputError(f"{what} is not UTF-8 text", source=source) from None


def read_json_file(path, *, what: str = "JSON file", limit: int = JSON_LIMIT_BYTES):
    """Parse a bounded JSON file; one-line errors naming the file.

    Returns
    -------
    object
        The parsed document.
    """
    source = str(path)
    text = _text(read_bounded_bytes(path, limit, what=what), source, what)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(
            f"not JSON ({exc.msg} at line {exc.lineno} column {exc.colno})", source=source
        ) from None
    except RecursionError:
        raise InputError("JSON nested too deeply", source=source) from None


def read_toml_file(path, *, what: str = "channel map", limit: int = TOML_LIMIT_BYTES) -> dict:
    """Parse a bounded TOML file; one-line errors naming the file."""
    import tomllib  # only channel maps need it: not loaded by every command

    source = str(path)
    text = _text(read_bounded_bytes(path, limit, what=what), source, what)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"not valid TOML: {exc}", source=source) from None
    except RecursionError:
        raise InputError("TOML nested too deeply", source=source) from None
