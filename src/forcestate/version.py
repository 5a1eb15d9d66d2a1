"""The installed version of forcestate (light: the CLI's ``--version`` imports only this)."""

from __future__ import annotations

import importlib.metadata

try:
    __version__ = importlib.metadata.version("forcestate")
except importlib.metadata.PackageNotFoundError:  # running from a source tree, not installed
    __version__ = "unknown"
