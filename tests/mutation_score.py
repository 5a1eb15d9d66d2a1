"""Mutation score per module from a finished ``mutmut run`` (``make mutation``).

Reads mutmut's result files (mutants/**/*.py.meta) and prints, per mutated module, the
mutants killed (a test failed, or the mutant timed out: an infinite loop the suite
stops), survived, and not reached by any selected test, and the score
killed / (killed + survived + not reached) with its Wilson 95 % interval (the sampling
error when only a sample was run, ``make mutation-sample``; mutants not run are counted
under "not run").  ``--survivors`` lists the surviving mutants by name (``mutmut show
NAME`` prints one's diff).
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

import numpy as np
from mutmut.stats import status_by_exit_code

KILLED = {"killed", "timeout", "segfault", "caught by type check"}


def wilson(killed: int, total: int, z: float = 1.959963984540054) -> tuple:
    """Wilson score interval of a binomial proportion (Wilson 1927)."""
    if total == 0:
        return float("nan"), float("nan")
    p = killed / total
    centre = (p + z * z / (2 * total)) / (1 + z * z / total)
    half = z * np.sqrt(p * (1 - p) / total + z * z / (4 * total * total)) / (1 + z * z / total)
    return centre - half, centre + half


def _codes(root: Path) -> dict:
    """{module: {mutant: exit code}} from the meta files under ``root``."""
    return {
        str(meta.relative_to(root)).removesuffix(".meta"): json.loads(meta.read_text())[
            "exit_code_by_key"
        ]
        for meta in sorted(root.rglob("*.py.meta"))
    }


def tally(root: Path, rerun: Path | None = None) -> dict:
    """{module: Counter of statuses} and the surviving mutant names, from the meta files.

    With ``rerun`` (a later run of some mutants, e.g. the survivors after new tests),
    its results replace the first run's for the mutants it ran.
    """
    codes = _codes(root)
    if rerun is not None:
        for module, later in _codes(rerun).items():
            codes[module].update({k: c for k, c in later.items() if c is not None})
    counts, survivors = {}, []
    for module, by_key in codes.items():
        counter = Counter()
        for key, code in by_key.items():
            status = status_by_exit_code[code]
            counter[status] += 1
            if status in ("survived", "no tests"):
                survivors.append((key, status))
        counts[module] = counter
    return {"counts": counts, "survivors": survivors}


def _interval(killed: int, judged: int) -> str:
    low, high = wilson(killed, judged)
    return f"{100 * low:.1f}-{100 * high:.1f} %"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=Path("mutants/src"))
    parser.add_argument("--rerun", type=Path, help="a later run whose results take over")
    parser.add_argument("--survivors", action="store_true")
    args = parser.parse_args(argv)
    result = tally(args.root, args.rerun)
    total = Counter()
    print(
        f"{'module':<28} {'mutants':>7} {'killed':>7} {'survived':>8} {'no test':>7} "
        f"{'not run':>7} {'score':>6}  95 % interval"
    )
    for module, counter in result["counts"].items():
        killed = sum(counter[s] for s in KILLED)
        survived, untested = counter["survived"], counter["no tests"]
        other = sum(counter.values()) - killed - survived - untested
        judged = killed + survived + untested
        total.update(killed=killed, survived=survived, untested=untested, other=other)
        print(
            f"{module:<28} {sum(counter.values()):7d} {killed:7d} {survived:8d} "
            f"{untested:7d} {other:7d} {100 * killed / max(judged, 1):5.1f}%  "
            f"{_interval(killed, judged)}"
        )
    judged = total["killed"] + total["survived"] + total["untested"]
    print(
        f"{'all':<28} {judged + total['other']:7d} {total['killed']:7d} "
        f"{total['survived']:8d} {total['untested']:7d} {total['other']:7d} "
        f"{100 * total['killed'] / max(judged, 1):5.1f}%  {_interval(total['killed'], judged)}"
    )
    if args.survivors:
        for name, status in result["survivors"]:
            print(f"{status:>9}  {name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
