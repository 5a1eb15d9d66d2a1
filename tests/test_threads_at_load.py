"""The command line starts OpenBLAS with one thread (forcestate.threads.one_blas_thread_at_load)
and runs its command without numpy's huge-page advice (forcestate.pages.small_pages)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

PROBE = (
    "import json, os, sys\n"
    "from forcestate.cli import main\n"
    "main(['--version'])\n"
    "from forcestate import cli\n"
    "seen = {}\n"
    "def probe(args):\n"
    "    try:\n"
    "        from numpy._core.multiarray import _set_madvise_hugepage as advice\n"
    "    except ImportError:  # numpy 1.26\n"
    "        from numpy.core.multiarray import _set_madvise_hugepage as advice\n"
    "    seen['during'] = advice(False)  # the setting the command runs with\n"
    "    advice(seen['during'])\n"
    "    return 0\n"
    "args = cli.build_parser().parse_args(['--version'])\n"
    "args.func, args.json, args.report, args.plots = probe, None, None, None\n"
    "cli._run(args)\n"
    "import numpy\n"
    "from threadpoolctl import threadpool_info\n"
    "blas = [i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas']\n"
    "try:\n"
    "    from numpy._core.multiarray import _set_madvise_hugepage\n"
    "except ImportError:  # numpy 1.26\n"
    "    from numpy.core.multiarray import _set_madvise_hugepage\n"
    "after = _set_madvise_hugepage(True)  # the setting restored after the command\n"
    "print(json.dumps({'env': os.environ.get('OPENBLAS_NUM_THREADS'), 'blas': blas,\n"
    "                  'during': seen['during'], 'after': after}))\n"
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


def test_cli_runs_its_command_without_huge_page_advice():
    env = {k: v for k, v in os.environ.items() if k != "NUMPY_MADVISE_HUGEPAGE"}
    seen = _probe(env)
    assert seen["during"] is False, seen
    assert seen["after"] is True, seen  # numpy's default, restored after the command


def test_users_huge_page_choice_is_kept():
    seen = _probe({**os.environ, "NUMPY_MADVISE_HUGEPAGE": "1"})
    assert seen["during"] is True, seen
