"""The benchmarks' way of running the CLI as a user does: a fresh process, timed."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path


def forcestate(*arguments, commands: list) -> float:
    """Run ``forcestate ARGUMENTS`` in a fresh process, record the command, return its
    wall time [s] (the console script beside this interpreter; its output discarded)."""
    command = ["forcestate", *map(str, arguments)]
    commands.append(" ".join(command))
    executable = Path(sys.executable).with_name("forcestate")
    start = time.perf_counter()
    subprocess.run([str(executable), *command[1:]], check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start
