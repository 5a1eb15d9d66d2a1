"""Automatic term selection (``terms="auto"``) on two batteries of seeded random joints.

Run: ``.venv/bin/python benchmarks/selection.py [--battery independent|forcestate]``.

``independent`` (default): joints integrated by :mod:`independent` (scipy LSODA,
rtol 1e-10, a hybrid stick-slip integrator written apart from forcestate).  Each of
``--joints`` (40) joints has a spring (k1, or a deadband spring k_db with x_db) and
0-6 more terms drawn from preload, k2, k3, k4, k5, b1, b2, b3, b_db (with k_db only),
f_f, g, f_s (with f_f only, v_s drawn), every one sized to carry 5-30 % of the
spring's RMS force on the reference motion (1 mm at 10 Hz); M = 0.9 kg; modulated
sine at 10 Hz, 40 cycles, 100 samples per cycle, peak force set for about 1 mm.
Every joint is identified at noise 0, 0.5 % and 1.5 % of each channel's RMS (force,
acceleration, displacement), with the mass given and with the mass fitted.  Not
drawn: kappa (never chosen from one record) and f_f_pos/f_f_neg (an exact
reparametrisation of preload + f_f; a chosen pair is compared as preload + f_f).

``forcestate``: the earlier battery of 30 joints from :func:`forcestate.simulate`
(0.5 % noise, mass given; floor 29/30).

``timing``: ``forcestate identify rec.npz --mass 0.9 --terms auto --json r.json``
against the same command with ``--terms k1,b1,k3,f_f`` on a 1e6-sample record (fresh
process each, alternating, medians).

Writes benchmarks/results/selection[_forcestate].json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from forcestate.errors import InputError
from forcestate.excitation import modulated_sine
from forcestate.io.atomic import atomic_write_text
from forcestate.pipeline import identify
from forcestate.recording import Recording
from forcestate.simulate import measure, simulate
from forcestate.terms import StateData, design_matrix

try:
    from benchmarks.independent import friction_level, noisy, simulate_joint, smooth_force
except ImportError:  # run as a script from the benchmarks folder
    from independent import friction_level, noisy, simulate_joint, smooth_force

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


def forcestate_battery(args) -> int:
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
    out = Path(__file__).parent / "results" / "selection_forcestate.json"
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


INDEPENDENT_EXTRA = ("preload", "k2", "k3", "k4", "k5", "b1", "b2", "b3", "b_db", "f_f", "g", "f_s")
FREQUENCY, AMPLITUDE, CYCLES, SAMPLES_PER_CYCLE = 10.0, 1e-3, 40, 100
NOISE_LEVELS = (0.0, 0.005, 0.015)


def _unit_column(name, x, v, x_db, v_s):
    """The term's force per unit coefficient on the reference motion (written here)."""
    if name == "preload":
        return np.ones_like(x)
    if name[0] in "kb" and name[1:].isdigit():
        return (x if name[0] == "k" else v) ** int(name[1:])
    if name == "b_db":
        return np.where(np.abs(x) > x_db, v, 0.0)
    if name == "f_f":
        return np.sign(v)
    if name == "g":
        return np.abs(x) * np.sign(v)
    if name == "f_s":
        return np.sign(v) * np.exp(-((v / v_s) ** 2))
    raise ValueError(name)


def independent_joint(rng: np.random.Generator) -> dict:
    """A random joint of 1-7 library terms, each 5-30 % of the spring's RMS force."""
    omega = 2 * np.pi * FREQUENCY
    t = np.linspace(0, 1 / FREQUENCY, 2001)[:-1]
    x, v = AMPLITUDE * np.sin(omega * t), AMPLITUDE * omega * np.cos(omega * t)
    joint = {}
    if rng.random() < 0.75:
        joint["k1"] = K1
        spring = K1 * x
    else:
        joint["k_db"] = K1
        joint["x_db"] = float(rng.uniform(0.15, 0.4) * AMPLITUDE)
        spring = smooth_force(joint, x, 0 * x)
    pool = [n for n in INDEPENDENT_EXTRA if n != "b_db" or "k_db" in joint]
    count = int(rng.integers(0, 7))
    drawn = list(rng.choice(pool, size=min(count, len(pool)), replace=False))
    if "f_s" in drawn and "f_f" not in drawn:
        drawn.remove("f_s")
    if "f_s" in drawn:
        joint["v_s"] = float(rng.uniform(0.1, 0.3) * AMPLITUDE * omega)
    spring_rms = float(np.sqrt(np.mean(spring**2)))
    for name in drawn:
        column = _unit_column(name, x, v, joint.get("x_db"), joint.get("v_s"))
        share = rng.uniform(0.05, 0.30)
        sign = rng.choice((-1.0, 1.0)) if name in ("preload", "k2", "b2") else 1.0
        joint[name] = float(sign * share * spring_rms / np.sqrt(np.mean(column**2)))
    return joint


def _peak_force(joint) -> float:
    """Peak applied force for about AMPLITUDE at the carrier (quasi-static plus inertia)."""
    omega = 2 * np.pi * FREQUENCY
    t = np.linspace(0, 1 / FREQUENCY, 2001)
    x, v = AMPLITUDE * np.sin(omega * t), AMPLITUDE * omega * np.cos(omega * t)
    total = smooth_force(joint, x, v) - MASS * omega**2 * x
    total = total + np.sign(v) * friction_level(joint, x, v)
    return float(np.max(np.abs(total)))


def _relative_errors(joint, result) -> dict:
    values = result.model.values()
    return {
        name: float(abs(values[name] / joint[name] - 1))
        for name in joint
        if name in values and joint[name] != 0
    }


def run_independent(joints: int, seed: int, first: int = 0) -> list:
    """Rows of the independent battery (one per joint, noise level and mass mode).

    Joints before ``first`` are drawn (and simulated, for the redraws) but not
    identified, so a battery can be split over processes.
    """
    rng = np.random.default_rng(seed)
    sample_rate = FREQUENCY * SAMPLES_PER_CYCLE
    rows, redrawn = [], 0
    for index in range(joints):
        start = time.perf_counter()
        for _attempt in range(20):  # a joint that runs away (softening) is drawn again
            joint = independent_joint(rng)
            try:
                sim = simulate_joint(
                    joint, MASS, FREQUENCY, _peak_force(joint), CYCLES, sample_rate
                )
            except RuntimeError:  # neither LSODA nor Radau integrates it: drawn again
                redrawn += 1
                continue
            peak = np.max(np.abs(sim["displacement"]))
            if np.isfinite(peak) and peak < 3 * AMPLITUDE:
                break
            redrawn += 1
        true_terms = {n for n in joint if n not in ("x_db", "v_s")}
        sim_seconds = time.perf_counter() - start
        if index < first:
            continue
        for noise in NOISE_LEVELS:
            channels = noisy(sim, noise, np.random.default_rng(7000 + index))
            recording = Recording.from_arrays(sample_rate=sample_rate, **channels)
            for fit_mass in (False, True):
                start = time.perf_counter()
                kwargs = {"fit_mass": True} if fit_mass else {"mass": MASS}
                try:
                    result = identify(recording, terms="auto", **kwargs)
                except InputError as exc:  # counted as a miss, with the reason
                    result, failure = None, str(exc)
                chosen = set() if result is None else canonical(result.model.terms)
                row = {
                    "joint": joint,
                    "noise": noise,
                    "fit_mass": fit_mass,
                    "true": sorted(true_terms),
                    "chosen": sorted(chosen),
                    "exact": chosen == true_terms,
                    "missed": sorted(true_terms - chosen),
                    "extra": sorted(chosen - true_terms),
                    "errors": {} if result is None else _relative_errors(joint, result),
                    "mass": None if result is None else result.model.mass.value,
                    "failure": None if result is not None else failure,
                    "seconds": time.perf_counter() - start,
                    "simulation_seconds": sim_seconds,
                }
                rows.append(row)
                print(
                    f"{index:3d} noise {100 * noise:3.1f}% {'M fit ' if fit_mass else 'M given'} "
                    f"{'ok ' if row['exact'] else 'BAD'} true {','.join(row['true']):<34} "
                    f"missed {','.join(row['missed']) or '-':<12} extra "
                    f"{','.join(row['extra']) or '-':<14} {row['seconds']:5.1f} s",
                    flush=True,
                )
    print(f"joints drawn again (ran away, or not integrable): {redrawn}")
    return rows


def independent_battery(args) -> int:
    rows = run_independent(args.joints, args.seed, args.first)
    table = independent_table(rows)
    print(table)
    suffix = f"_from{args.first}" if args.first else ""
    out = Path(__file__).parent / "results" / f"selection{suffix}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, json.dumps({"table": table, "rows": rows}, indent=2))
    return 0


def independent_table(rows) -> str:
    """Markdown table: exact-set rate per noise level and mass mode."""
    lines = ["| noise | mass given | mass fitted |", "|---|---|---|"]
    for noise in sorted({r["noise"] for r in rows}):
        cells = []
        for fit_mass in (False, True):
            group = [r for r in rows if r["noise"] == noise and r["fit_mass"] == fit_mass]
            hits = sum(r["exact"] for r in group)
            cells.append(f"{hits}/{len(group)} = {100 * hits / max(len(group), 1):.1f} %")
        lines.append(f"| {100 * noise:.1f} % | {cells[0]} | {cells[1]} |")
    return "\n".join(lines)


def timing_battery(args) -> int:
    """``identify --terms auto`` against fixed terms on a 1e6-sample record, fresh processes.

    The record is :mod:`user_path`'s (k1, b1, k3, f_f with 0.5 % noise); each command
    runs ``--repeats`` times, alternating, and the medians and CPU load are printed.
    """
    import os
    import resource
    import tempfile

    try:
        from benchmarks.cli_timing import forcestate
        from benchmarks.user_path import record
    except ImportError:  # run as a script from the benchmarks folder
        from cli_timing import forcestate
        from user_path import record

    path = record(int(args.samples), ".npz")
    out = Path(tempfile.gettempdir()) / "forcestate-selection-timing.json"
    commands: list = []
    times: dict = {"k1,b1,k3,f_f": [], "auto": []}
    cpu: dict = {terms: [] for terms in times}
    arguments = ("--mass", 0.9, "--json", out, "--quiet")
    for _ in range(args.repeats):
        for terms in times:
            load = os.getloadavg()[0]
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            seconds = forcestate("identify", path, "--terms", terms, *arguments, commands=commands)
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            used = after.ru_utime - before.ru_utime, after.ru_stime - before.ru_stime
            times[terms].append(seconds)
            cpu[terms].append(used)
            print(
                f"--terms {terms:<13} {seconds:6.2f} s wall, {used[0]:5.2f} s user, "
                f"{used[1]:5.2f} s sys (load {load:.1f})",
                flush=True,
            )
    fixed, auto = (float(np.median(times[t])) for t in times)
    user = [float(np.median([u for u, _ in cpu[t]])) for t in times]
    chosen = json.loads(out.read_text())["selection"]["chosen"]
    print(
        f"median: fixed terms {fixed:.2f} s, --terms auto {auto:.2f} s "
        f"(+{auto - fixed:.2f} s wall; user CPU {user[0]:.2f} / {user[1]:.2f} s, "
        f"+{user[1] - user[0]:.2f} s; chosen {', '.join(chosen)})"
    )
    for command in dict.fromkeys(commands):
        print("  " + command)
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument(
        "--battery", choices=("independent", "forcestate", "timing"), default="independent"
    )
    parser.add_argument("--samples", type=float, default=1e6, help="timing: record length")
    parser.add_argument("--repeats", type=int, default=3, help="timing: runs per command")
    parser.add_argument("--joints", type=int, default=None)
    parser.add_argument("--seed", type=int, default=2024)
    parser.add_argument("--first", type=int, default=0, help="identify joints from this index")
    args = parser.parse_args(argv)
    if args.battery == "timing":
        return timing_battery(args)
    if args.battery == "forcestate":
        args.joints = 30 if args.joints is None else args.joints
        return forcestate_battery(args)
    args.joints = 40 if args.joints is None else args.joints
    return independent_battery(args)


if __name__ == "__main__":
    raise SystemExit(main())
