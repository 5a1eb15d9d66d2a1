"""Provenance of results: which input files (by SHA-256) produced them."""

from __future__ import annotations

import hashlib
from pathlib import Path

from forcestate.errors import InputError


def sha256_of(path, chunk_bytes: int = 1 << 20) -> str:
    """Hex SHA-256 digest of a file's bytes."""
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as stream:
            for block in iter(lambda: stream.read(chunk_bytes), b""):
                digest.update(block)
    except OSError as exc:
        raise InputError(f"cannot read file ({exc.strerror or exc})", source=str(path)) from None
    return digest.hexdigest()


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
