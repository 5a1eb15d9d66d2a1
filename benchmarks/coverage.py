"""Calibration of the HAC 95 % intervals of k1 and b1 over seeded noisy simulations.

Run: ``.venv/bin/python benchmarks/coverage.py [--runs 60]``.  Prints the coverage
table and writes benchmarks/results/coverage.json.  Floor: 90-99 % for each.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from forcestate.excitation import modulated_sine
from forcestate.io.atomic import atomic_write_text
from forcestate.pipeline import identify
from forcestate.simulate import measure, simulate

TRUTH = {"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10}
MASS = 0.9
NOISE = 0.01


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=60)
    args = parser.parse_args(argv)
    excitation = modulated_sine(10.0, 100.0, 60, 2000.0)
    sim = simulate(TRUTH, MASS, excitation.force, excitation.sample_rate)
    hits = {name: [] for name in ("k1", "b1", "k3")}
    z = {name: [] for name in hits}
    for seed in range(args.runs):
        recording = measure(
            sim,
            noise={"force": NOISE, "acceleration": NOISE, "displacement": NOISE},
            rng=np.random.default_rng(seed),
        )
        result = identify(recording, mass=MASS, terms=tuple(TRUTH))
        for name in hits:
            p = result.parameters[name]
            hits[name].append(bool(p.ci95[0] <= TRUTH[name] <= p.ci95[1]))
            z[name].append((p.value - TRUTH[name]) / p.stderr)
    rows = {
        name: {
            "coverage": float(np.mean(hits[name])),
            "mean_z": float(np.mean(z[name])),
            "std_z": float(np.std(z[name])),
        }
        for name in hits
    }
    print(f"95 % interval coverage over {args.runs} seeded runs ({100 * NOISE:.0f} % noise)")
    print(f"{'param':<6} {'coverage':>9} {'mean z':>8} {'std z':>7}  floor 90-99 %")
    for name, row in rows.items():
        flag = "ok" if 0.90 <= row["coverage"] <= 0.99 else "OUT"
        if name == "k3":
            flag = "(info)"
        print(
            f"{name:<6} {100 * row['coverage']:8.1f}% {row['mean_z']:8.3f} "
            f"{row['std_z']:7.3f}  {flag}"
        )
    out = Path(__file__).parent / "results" / "coverage.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    payload = {"runs": args.runs, "noise": NOISE, "truth": TRUTH, "mass": MASS, "rows": rows}
    atomic_write_text(out, json.dumps(payload, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
