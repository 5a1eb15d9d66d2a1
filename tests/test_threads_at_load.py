"""The command line starts OpenBLAS with one thread and numpy without huge-page advice
(forcestate.threads.one_blas_thread_at_load, small_pages_at_load)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

PROBE = (
    "import json, os, sys\n"
    "from forcestate.cli import main\n"
    "main(['--version'])\n"
    "import numpy\n"
    "from threadpoolctl import threadpool_info\n"
    "blas = [i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas']\n"
    "try:\n"
    "    from numpy._core.multiarray import _set_madvise_hugepage\n"
    "except ImportError:  # numpy 1.26\n"
    "    from numpy.core.multiarray import _set_madvise_hugepage\n"
    "hugepage = _set_madvise_hugepage(True)  # returns the setting numpy started with\n"
    "print(json.dumps({'env': os.environ.get('OPENBLAS_NUM_THREADS'), 'blas': blas,\n"
    "                  'hugepage': hugepage}))\n"
)


def _probe(env: dict) -> dict:
    done = subprocess.run(
        [sys.executable, "-c", PROBE], capture_output=True, text=True, check=True, env=env
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_cli_loads_openblas_with_one_thread():
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    seen = _probe(env)
    assert seen["env"] == "1", seen
    assert seen["blas"] and all(n == 1 for n in seen["blas"]), seen


def test_users_openblas_threads_are_kept():
    seen = _probe({**os.environ, "OPENBLAS_NUM_THREADS": "2"})
    assert seen["env"] == "2", seen
    assert all(n == 2 for n in seen["blas"]), seen


def test_cli_loads_numpy_without_huge_page_advice():
    env = {k: v for k, v in os.environ.items() if k != "NUMPY_MADVISE_HUGEPAGE"}
    assert _probe(env)["hugepage"] is False


def test_users_huge_page_choice_is_kept():
    assert _probe({**os.environ, "NUMPY_MADVISE_HUGEPAGE": "1"})["hugepage"] is True
