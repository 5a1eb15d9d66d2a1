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
