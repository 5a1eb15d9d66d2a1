"""Memory detection over 20 seeds: linear-memory joint vs the same joint without memory.

A joint M x'' + k1 x + b1 x' + kappa q = F, q' + p q = x' (p near the middle test
frequency) is tested with the paper's modulated sine at three frequencies a decade
apart (0.2, 2, 20 Hz; 20 carrier cycles at 100 samples per cycle), every channel
(force, acceleration, displacement) with 0.4 % white noise, states by the paper's
observer, the mass known.  Right for the memory joint: memory detected, kind
"linear", kappa and p within 5 %.  Right for the joint without memory (kappa = 0):
no memory detected, and the chi-square homogeneity of (k_eff, b_eff) across tests
is not significant (so they agree within their uncertainties).  Floor: 19/20 right
for both.  A third battery repeats the joint without memory with the mass fitted
jointly over the tests (``--fit-mass``; the mass from the smoother's states): right
when no memory is reported and the mass is within 3 of its standard errors of 1 kg.

Run: ``.venv/bin/python benchmarks/memory_detection.py [--seeds 20]``.
Writes ``benchmarks/results/memory_detection.json``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from forcestate.excitation import modulated_sine
from forcestate.io import write_json
from forcestate.memory import analyse_memory
from forcestate.memory.analysis import KINDS
from forcestate.simulate import measure, simulate

HERE = Path(__file__).resolve().parent
MASS = 1.0
K1 = 1e5
B1 = 5.0
KAPPA = 5e4
FREQUENCIES = (0.2, 2.0, 20.0)
P = 2.0 * np.pi * FREQUENCIES[1]
FORCE_AMPLITUDE = 100.0
CYCLES = 20
NOISE = 0.004
TOLERANCE = 0.05
FLOOR = 19


def test_records(parameters: dict, seed: int) -> list:
    """Three noisy modulated-sine records of one joint."""
    rng = np.random.default_rng(seed)
    records = []
    for frequency in FREQUENCIES:
        excitation = modulated_sine(frequency, FORCE_AMPLITUDE, CYCLES, 100.0 * frequency)
        sim = simulate(parameters, MASS, excitation.force, excitation.sample_rate)
        records.append(
            measure(
                sim,
                noise={"force": NOISE, "acceleration": NOISE, "displacement": NOISE},
                rng=rng,
            )
        )
    return records


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    args = parser.parse_args(argv)
    start = time.perf_counter()
    memory_rows, plain_rows, fit_rows = [], [], []
    for seed in range(args.seeds):
        result = analyse_memory(
            test_records({"k1": K1, "b1": B1, "kappa": KAPPA, "p": P}, seed), mass=MASS
        )
        model = result.linear_memory
        kappa_err = abs(model.kappa / KAPPA - 1.0) if model else float("nan")
        p_err = abs(model.p / P - 1.0) if model else float("nan")
        right = (
            result.memory_detected
            and result.kind == "linear"
            and kappa_err < TOLERANCE
            and p_err < TOLERANCE
        )
        memory_rows.append(
            {
                "seed": seed,
                "kind": result.kind,
                "kappa_rel_error": kappa_err,
                "p_rel_error": p_err,
                "fit_p_value": result.linear_memory_test.p_value if model else None,
                "right": bool(right),
            }
        )
        plain_records = test_records({"k1": K1, "b1": B1}, seed + 1000)
        plain = analyse_memory(plain_records, mass=MASS, estimator="observer")
        fitted = analyse_memory(plain_records)
        joint = fitted.joint_mass
        fit_rows.append(
            {
                "seed": seed,
                "kind": fitted.kind,
                "mass": joint.mass,
                "mass_stderr": joint.stderr,
                "frequency_p_value": fitted.frequency_test.p_value,
                "right": bool(
                    not fitted.memory_detected and abs(joint.mass - MASS) < 3.0 * joint.stderr
                ),
            }
        )
        agree = not plain.frequency_test.significant
        plain_rows.append(
            {
                "seed": seed,
                "kind": plain.kind,
                "frequency_p_value": plain.frequency_test.p_value,
                "amplitude_p_value": plain.amplitude_test.p_value,
                "k_eff": [t.k_eff for t in plain.tests],
                "b_eff": [t.b_eff for t in plain.tests],
                "right": bool(not plain.memory_detected and agree),
            }
        )
    seconds = time.perf_counter() - start
    print(
        f"{'seed':>4} | {'memory: kind':>12} {'dkappa':>8} {'dp':>8} {'ok':>3} | "
        f"{'no memory: kind':>15} {'p(freq)':>8} {'p(ampl)':>8} {'ok':>3}"
    )
    for m, n in zip(memory_rows, plain_rows, strict=True):
        print(
            f"{m['seed']:4d} | {m['kind']:>12} {m['kappa_rel_error']:8.2%} {m['p_rel_error']:8.2%} "
            f"{'y' if m['right'] else 'N':>3} | {n['kind']:>15} {n['frequency_p_value']:8.3f} "
            f"{n['amplitude_p_value']:8.3f} {'y' if n['right'] else 'N':>3}"
        )
    for key in ("frequency_p_value", "amplitude_p_value"):
        values = np.sort([r[key] for r in plain_rows])
        print(
            f"no-memory {key} (uniform on [0, 1] when the errors are right): "
            f"quartiles {np.percentile(values, [25, 50, 75]).round(3).tolist()}, "
            f"fraction < 0.05 {np.mean(values < 0.05):.2f}"
        )
    masses = np.array([r["mass"] for r in fit_rows])
    z = (masses - MASS) / np.array([r["mass_stderr"] for r in fit_rows])
    print(
        f"no-memory, mass fitted: mass mean {masses.mean():.4f} kg, spread {masses.std():.4f} kg, "
        f"(M - 1)/stderr mean {z.mean():.2f}, rms {np.sqrt(np.mean(z**2)):.2f}; kinds "
        + ", ".join(f"{k} {sum(r['kind'] == k for r in fit_rows)}" for k in KINDS)
    )
    memory_right = sum(r["right"] for r in memory_rows)
    fit_right = sum(r["right"] for r in fit_rows)
    plain_right = sum(r["right"] for r in plain_rows)
    floor = FLOOR * args.seeds / 20.0
    passed = memory_right >= floor and plain_right >= floor
    print(
        f"\nlinear memory detected with kappa, p within 5 %: {memory_right}/{args.seeds}\n"
        f"no memory reported for the spring-damper, k_eff/b_eff consistent: "
        f"{plain_right}/{args.seeds}\n"
        f"no memory with the mass fitted (--fit-mass), mass within 3 stderr: "
        f"{fit_right}/{args.seeds} (reported, no floor)\n"
        f"floor {FLOOR}/20 for both: {'PASS' if passed else 'FAIL'} ({seconds:.0f} s)"
    )
    out = HERE / "results"
    out.mkdir(exist_ok=True)
    write_json(
        out / "memory_detection.json",
        {
            "memory_joint": memory_rows,
            "no_memory_joint": plain_rows,
            "memory_right": memory_right,
            "no_memory_right": plain_right,
            "no_memory_fit_mass": fit_rows,
            "no_memory_fit_mass_right": fit_right,
            "seeds": args.seeds,
            "floor": FLOOR,
            "pass": passed,
            "setup": {
                "mass": MASS,
                "k1": K1,
                "b1": B1,
                "kappa": KAPPA,
                "p": P,
                "frequencies_hz": list(FREQUENCIES),
                "noise": NOISE,
                "cycles": CYCLES,
            },
        },
    )
    return 0 if passed else 1


if __name__ == "__main__":
    sys.exit(main())
