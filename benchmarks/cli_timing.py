"""The benchmarks' way of running the CLI as a user does: a fresh process, timed.

The child processes run with the user's ordinary environment for bytecode: the
developers' shells set ``PYTHONDONTWRITEBYTECODE=1``, which makes every fresh process
compile forcestate's ~60 modules again (0.05-0.1 CPU-s a run) where an installed
package loads its ``.pyc`` files.  :func:`user_environment` drops the variable from the
children's environment and :func:`warm_bytecode` compiles the package once before any
timing, as ``pip install`` does.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

BYTECODE_VARIABLE = "PYTHONDONTWRITEBYTECODE"


def user_environment(base: dict | None = None) -> dict:
    """``base`` (default: this process's environment) without PYTHONDONTWRITEBYTECODE."""
    env = dict(os.environ if base is None else base)
    env.pop(BYTECODE_VARIABLE, None)
    return env


def warm_bytecode(env: dict | None = None) -> None:
    """Compile forcestate's modules to ``__pycache__`` once (``compileall``), with the
    interpreter and environment the timed children use."""
    import importlib.util

    spec = importlib.util.find_spec("forcestate")
    folder = Path(spec.origin).parent
    subprocess.run(
        [sys.executable, "-m", "compileall", "-q", str(folder)],
        check=True,
        env=env or user_environment(),
        stdout=subprocess.DEVNULL,
    )


def forcestate(*arguments, commands: list) -> float:
    """Run ``forcestate ARGUMENTS`` in a fresh process, record the command, return its
    wall time [s] (the console script beside this interpreter; its output discarded;
    the user's environment for bytecode, :func:`user_environment`)."""
    command = ["forcestate", *map(str, arguments)]
    commands.append(" ".join(command))
    executable = Path(sys.executable).with_name("forcestate")
    start = time.perf_counter()
    subprocess.run(
        [str(executable), *command[1:]],
        check=True,
        stdout=subprocess.DEVNULL,
        env=user_environment(),
    )
    return time.perf_counter() - start
