"""Automatic term selection on seeded random joints (``terms="auto"``).

Run: ``.venv/bin/python benchmarks/selection.py [--joints 30]``.  Each joint has
k1 (or a deadband spring k_db with x_db) and each of b1, k2, k3, b3, preload,
f_f, g, f_s (with v_s, only with f_f) with probability 0.35, with a random
size: the damping ratio of b1 1-5 %, every other term an RMS force of 3-20 %
of the spring's on a 1 mm, 10 Hz reference motion.  M = 0.9 kg, modulated sine
at 10 Hz, 100 N, 60 cycles, 2 kHz; 0.5 % noise on force, acceleration and
displacement.  The selector searches the whole library
(:data:`forcestate.fit.selection.DEFAULT_LIBRARY`).  Not drawn: kappa (with one
carrier frequency q is a combination of x and x', so kappa, p trade off against
k1, b1) and f_f_pos/f_f_neg (an exact reparametrisation of preload + f_f).
Scoring treats exactly equivalent models as a match: on the fitted samples (away
from zero velocity) f_f_pos + f_f_neg spans the same functions as preload + f_f,
so a chosen or true pair is rewritten as {preload, f_f} before the sets are
compared (a chosen pair for a true f_f alone then counts as an extra preload).
Prints the exact-set rate (floor 90 %) and the missed/extra count per term;
writes benchmarks/results/selection.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from forcestate.excitation import modulated_sine
from forcestate.io.atomic import atomic_write_text
from forcestate.pipeline import identify
from forcestate.simulate import measure, simulate
from forcestate.terms import StateData, design_matrix

MASS = 0.9
K1 = 1.0e5
OPTIONAL = ("b1", "k2", "k3", "b3", "preload", "f_f", "g", "f_s")


def random_joint(rng: np.random.Generator) -> dict:
    """A random joint: coefficient and shape values by name."""
    amplitude, omega = 1e-3, 2 * np.pi * 10.0
    t = np.linspace(0, 1, 4001)
    x, v = amplitude * np.sin(omega * t), amplitude * omega * np.cos(omega * t)
    joint = {}
    if rng.random() < 0.8:
        joint["k1"] = K1
    else:
        joint["k_db"] = K1
        joint["x_db"] = float(rng.uniform(0.15, 0.4) * amplitude)
    drawn = [name for name in OPTIONAL if rng.random() < 0.35]
    if "f_s" in drawn and "f_f" not in drawn:
        drawn.remove("f_s")
    shape = {"v_s": float(rng.uniform(0.1, 0.3) * amplitude * omega)}
    spring_rms = K1 * amplitude / np.sqrt(2)
    for name in drawn:
        if name == "b1":
            zeta = rng.uniform(0.01, 0.05)
            joint["b1"] = float(2 * zeta * np.sqrt(K1 * MASS))
            continue
        column = design_matrix((name,), StateData(x, v, 4000.0), shape)[:, 0]
        rms = float(np.sqrt(np.mean(column**2)))
        joint[name] = float(rng.uniform(0.03, 0.2) * spring_rms / rms)
        if name == "f_s":
            joint["v_s"] = shape["v_s"]
    return joint


def canonical(terms) -> set:
    """The term set with the asymmetric friction pair written as preload + f_f."""
    out = set(terms)
    if {"f_f_pos", "f_f_neg"} <= out:
        out -= {"f_f_pos", "f_f_neg"}
        out |= {"preload", "f_f"}
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--joints", type=int, default=30)
    parser.add_argument("--seed", type=int, default=2024)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    excitation = modulated_sine(10.0, 100.0, 60, 2000.0)
    rows, missed, extra = [], {}, {}
    for index in range(args.joints):
        joint = random_joint(rng)
        true_terms = {n for n in joint if n not in ("x_db", "v_s")}
        sim = simulate(joint, MASS, excitation.force, excitation.sample_rate)
        recording = measure(
            sim,
            noise={"force": 0.005, "acceleration": 0.005, "displacement": 0.005},
            rng=np.random.default_rng(1000 + index),
        )
        start = time.perf_counter()
        result = identify(recording, mass=MASS, terms="auto")
        seconds = time.perf_counter() - start
        chosen = canonical(result.model.terms)
        for name in true_terms - chosen:
            missed[name] = missed.get(name, 0) + 1
        for name in chosen - true_terms:
            extra[name] = extra.get(name, 0) + 1
        exact = chosen == true_terms
        rows.append(
            {
                "joint": joint,
                "true": sorted(true_terms),
                "chosen": sorted(result.model.terms),
                "exact": exact,
                "seconds": seconds,
            }
        )
        print(
            f"{index:3d} {'ok ' if exact else 'BAD'} true {','.join(sorted(true_terms)):<34} "
            f"chosen {','.join(sorted(chosen)):<34} {seconds:5.1f} s",
            flush=True,
        )
    rate = float(np.mean([r["exact"] for r in rows]))
    print(f"\nexact set chosen in {100 * rate:.1f} % of {args.joints} joints (floor 90 %)")
    print(f"{'term':<10} {'missed':>7} {'extra':>7}")
    for name in sorted(set(missed) | set(extra)):
        print(f"{name:<10} {missed.get(name, 0):7d} {extra.get(name, 0):7d}")
    out = Path(__file__).parent / "results" / "selection.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    total = float(sum(r["seconds"] for r in rows))
    print(f"selection time: {total:.0f} s in all, {total / len(rows):.1f} s per joint")
    payload = {
        "exact_rate": rate,
        "missed": missed,
        "extra": extra,
        "seconds": total,
        "rows": rows,
    }
    atomic_write_text(out, json.dumps(payload, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
