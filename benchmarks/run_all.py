"""Run every benchmark: ``make bench``.

Runs :mod:`scale` (identify on 1e5..1e7 samples with peers, simulation throughput,
and a 1e8-sample HDF5 record streamed from /tmp), then every other script in this
folder that defines ``main`` (each in its own subprocess).  Each script prints its
table and writes JSON into ``benchmarks/results/``.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    failures = []
    others = sorted(
        path
        for path in HERE.glob("*.py")
        if path.name not in ("run_all.py", "scale.py") and "def main" in path.read_text()
    )
    scripts = [HERE / "scale.py", *others]
    for script in scripts:
        extra = ["--hdf5", "1e8"] if script.name == "scale.py" and "--no-hdf5" not in argv else []
        print(f"== {script.name}", flush=True)
        done = subprocess.run([sys.executable, str(script), *extra], check=False)
        if done.returncode != 0:
            failures.append(script.name)
    if failures:
        print(f"failed: {', '.join(failures)}", file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
