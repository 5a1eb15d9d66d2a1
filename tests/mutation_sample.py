"""A seeded, stratified sample of mutant names (``make mutation-sample``).

The full run of the listed modules is about 3000 mutants, more than an hour on the
shared 2-core machine; this draws the same fraction of every module's mutants with a
fixed seed (numpy default_rng(17)), so the score of the sample estimates each module's
and the total's, with a binomial interval (``tests/mutation_score.py`` prints it).
Reads the names from the meta files of a generated mutants/ tree; prints one a line.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def sample(root: Path, fraction: float, seed: int = 17) -> list:
    rng = np.random.default_rng(seed)
    names = []
    for meta in sorted(root.rglob("*.py.meta")):
        keys = sorted(json.loads(meta.read_text())["exit_code_by_key"])
        count = max(1, round(fraction * len(keys)))
        names += sorted(rng.choice(keys, size=count, replace=False).tolist())
    return names


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=Path("mutants/src"))
    parser.add_argument("--fraction", type=float, default=0.12)
    args = parser.parse_args(argv)
    print("\n".join(sample(args.root, args.fraction)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
