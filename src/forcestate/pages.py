"""Small memory pages for the record-sized arrays of a run, where huge pages cost more.

numpy asks the kernel to back each array of 4 MiB or more with transparent huge pages
(``madvise(MADV_HUGEPAGE)``, where THP is set to ``madvise``).  On a virtual machine that
returns free memory to its host (virtio-balloon free page reporting, as under Firecracker)
free 2 MiB blocks are the ones handed back, so every fresh huge page is faulted in from the
host: first touch of a new 320 MB array took 0.8-1.1 s here (1.8 s of system time for two),
against 0.13-0.2 s with 4 KiB pages; on a 1e7-sample record the smoother's states took
2.3 s instead of 0.5 s and ``F - M x''`` 0.65 s instead of 0.07 s.  On a machine where huge
pages are cheap the small ones cost a little more page faulting (of the order of 0.1 s per
GB), far less than they save here.

:func:`small_pages` turns numpy's advice off for the duration of a call (a decorator or a
context) and restores it after, unless ``NUMPY_MADVISE_HUGEPAGE`` is set: the user's choice
wins.  The switch is numpy's (process-wide, as the environment variable is): arrays other
threads allocate meanwhile get small pages too, which changes nothing but their page size.
"""

from __future__ import annotations

import contextlib
import os

try:  # numpy >= 2
    from numpy._core.multiarray import _set_madvise_hugepage
except ImportError:  # pragma: no cover - numpy 1.26
    try:
        from numpy.core.multiarray import _set_madvise_hugepage
    except ImportError:
        _set_madvise_hugepage = None


@contextlib.contextmanager
def small_pages():
    """Context (or decorator, ``@small_pages()``) in which numpy advises no huge pages.

    Each exit restores the setting its entry found (nesting is safe).
    """
    if _set_madvise_hugepage is None or "NUMPY_MADVISE_HUGEPAGE" in os.environ:
        yield
        return
    previous = _set_madvise_hugepage(False)
    try:
        yield
    finally:
        _set_madvise_hugepage(previous)


def _mapping_of(array):
    """The ``mmap.mmap`` an array is a view of (through its bases), or None."""
    import mmap

    base, seen = array, 0
    while base is not None and seen < 16:
        if isinstance(base, mmap.mmap):
            return base
        base = base.obj if isinstance(base, memoryview) else getattr(base, "base", None)
        seen += 1
    return None


def release_pages(array) -> bool:
    """Drop this process's resident pages of an array mapped from a file; True if it was.

    For a view of a read-only file mapping (the ``.npz`` members of
    :mod:`forcestate.io.npzmap`) the pages leave the process's resident set
    (``madvise(MADV_DONTNEED)``) but stay in the page cache: a later read faults them back
    in from there, with the same values.  Arrays that are not file mappings are left alone.
    """
    import mmap

    mapping = _mapping_of(array)
    advice = getattr(mmap, "MADV_DONTNEED", None)
    if mapping is None or advice is None or mapping.closed:
        return False
    try:
        mapping.madvise(advice)
    except (OSError, ValueError):
        return False
    return True
