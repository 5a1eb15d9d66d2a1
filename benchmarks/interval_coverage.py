"""Calibration of the 95 % intervals of k1 and b1 over seeded noisy simulations.

Run: ``.venv/bin/python benchmarks/interval_coverage.py [--runs 60]``.  A cubic joint
(k1, b1, k3; M = 0.9 kg, modulated sine 10 Hz, 100 N, 60 cycles, 2 kHz) is
measured with 1 % white noise on force, acceleration and displacement, and fitted
with the true terms and the known mass.  Each seed's states are estimated once per
smoother setting (the default GCV jerk intensity, and ``jerk_method="likelihood"``);
rows: the default fit (batch-means covariance, states divided by their measured
in-band gain, ``restore_gain=True``), the same without the gain restoration, with
Newey-West HAC, and with the likelihood jerk intensity.
Prints coverage, mean and sd of z = (estimate - truth) / stderr per row and writes
benchmarks/results/coverage.json.  Floor: 90-99 % for k1 and b1.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from forcestate.estimation import estimate_states
from forcestate.excitation import modulated_sine
from forcestate.io.atomic import atomic_write_text
from forcestate.pipeline import identify
from forcestate.simulate import measure, simulate

TRUTH = {"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10}
MASS = 0.9
NOISE = 0.01
SMOOTHERS = {"gcv": {}, "likelihood": {"jerk_method": "likelihood"}}
CONFIGS = (  # label, smoother, restore_gain, covariance
    ("default", "gcv", True, "batch-means"),
    ("no restore_gain", "gcv", False, "batch-means"),
    ("hac", "gcv", True, "hac"),
    ("likelihood jerk", "likelihood", True, "batch-means"),
)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=60)
    args = parser.parse_args(argv)
    excitation = modulated_sine(10.0, 100.0, 60, 2000.0)
    sim = simulate(TRUTH, MASS, excitation.force, excitation.sample_rate)
    z = {config: {n: [] for n in TRUTH} for config in CONFIGS}
    start = time.perf_counter()
    for seed in range(args.runs):
        recording = measure(
            sim,
            noise={"force": NOISE, "acceleration": NOISE, "displacement": NOISE},
            rng=np.random.default_rng(seed),
        )
        states = {k: estimate_states(recording, "smoother", **o) for k, o in SMOOTHERS.items()}
        for config in CONFIGS:
            _, smoother, restore, cov = config
            result = identify(
                recording,
                mass=MASS,
                terms=tuple(TRUTH),
                states=states[smoother],
                covariance=cov,
                restore_gain=restore,
            )
            for name in TRUTH:
                p = result.parameters[name]
                inside = bool(p.ci95[0] <= TRUTH[name] <= p.ci95[1])
                z[config][name].append(((p.value - TRUTH[name]) / p.stderr, inside))
    seconds = time.perf_counter() - start
    rows = []
    for (label, smoother, restore, cov), by_name in z.items():
        for name, pairs in by_name.items():
            zs = np.array([a for a, _ in pairs])
            rows.append(
                {
                    "config": label,
                    "smoother_jerk": smoother,
                    "restore_gain": restore,
                    "covariance": cov,
                    "param": name,
                    "coverage": float(np.mean([b for _, b in pairs])),
                    "mean_z": float(np.mean(zs)),
                    "std_z": float(np.std(zs)),
                }
            )
    print(f"95 % interval coverage over {args.runs} seeded runs ({100 * NOISE:.0f} % noise)")
    print(
        f"{'config':<16} {'covariance':<12} {'param':<6} {'coverage':>9} {'mean z':>8} "
        f"{'std z':>7}  floor 90-99 %"
    )
    for row in rows:
        ok = 0.90 <= row["coverage"] <= 0.99
        flag = "(info)" if row["param"] == "k3" else ("ok" if ok else "OUT")
        print(
            f"{row['config']:<16} {row['covariance']:<12} {row['param']:<6} "
            f"{100 * row['coverage']:8.1f}% {row['mean_z']:8.3f} {row['std_z']:7.3f}  {flag}"
        )
    print(f"{seconds:.0f} s")
    out = Path(__file__).parent / "results" / "coverage.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "runs": args.runs,
        "noise": NOISE,
        "truth": TRUTH,
        "mass": MASS,
        "seconds": seconds,
        "rows": rows,
    }
    atomic_write_text(out, json.dumps(payload, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
