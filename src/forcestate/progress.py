"""Progress bars for long runs: tqdm on a terminal, silent otherwise.

A bar is drawn only when the output stream is a TTY, ``quiet`` is False and tqdm
is installed; in every other case the iterable is returned untouched, so logs,
pipes and tests stay clean.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable


def bar_enabled(*, quiet: bool = False, stream=None) -> bool:
    """True when a progress bar would be drawn on ``stream`` (default stderr)."""
    if quiet:
        return False
    stream = sys.stderr if stream is None else stream
    try:
        if not stream.isatty():
            return False
    except (AttributeError, ValueError):
        return False
    try:
        import tqdm  # noqa: F401
    except ImportError:
        return False
    return True


def progress(
    iterable: Iterable,
    *,
    total: int | None = None,
    desc: str | None = None,
    unit: str = "it",
    quiet: bool = False,
    stream=None,
) -> Iterable:
    """Wrap ``iterable`` in a progress bar when one should be shown.

    Parameters
    ----------
    iterable : iterable
        What to iterate over.
    total : int, optional
        Number of items, when ``len(iterable)`` does not give it.
    desc : str, optional
        Label in front of the bar.
    unit : str
        Name of one item (``"test"``, ``"file"``, ``"resample"``).
    quiet : bool
        Never draw a bar (the ``--quiet`` flag).
    stream : file, optional
        Where the bar goes; stderr by default.

    Returns
    -------
    iterable
        The same items, in the same order.
    """
    if not bar_enabled(quiet=quiet, stream=stream):
        return iterable
    from tqdm import tqdm

    return tqdm(
        iterable,
        total=total,
        desc=desc,
        unit=unit,
        file=sys.stderr if stream is None else stream,
        leave=False,
        dynamic_ncols=True,
    )
