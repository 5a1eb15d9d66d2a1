"""Silverbox benchmark through the CLI: free-run errors of identified force-state models.

What a new user does, and nothing else: the multisine estimation part (first 75 % of
samples 40650:127400) written as a CSV of time, force, displacement; ``forcestate
identify`` on it; ``forcestate simulate --model ... --initial measured`` on each test
set (the full arrow, its first 32,000 samples "no extrapolation", the multisine test
set); the RMS errors in mV beside the published ones.  The commands are printed.

Every choice is made on the estimation data:
- the state estimate: ``--objective displacement`` on this displacement-only,
  band-limited record defaults to ``--estimator spectral`` (FFT derivatives, cut-off
  from the estimation force's spectrum);
- the term set: ``--terms auto`` with ``--objective displacement`` (the selection on the
  compliance-weighted design, its size chosen by a free run on the estimation record's
  last 20 %, ``fit/objective.py``; mass fitted); the later runs repeat the chosen terms
  with their shape values fixed (``--shape``), so the selection runs once;
- the refinement: ``--refine simulation`` on the estimation data, started from the
  displacement-objective fit.

Rows: *equation objective* (the paper's fit, default smoother states), *displacement
objective* (compliance-weighted linear fit), *refined* (simulation error).

Run: ``.venv/bin/python benchmarks/silverbox.py [--data PATH] [--report OUT.html]``.
Writes ``benchmarks/results/silverbox.json`` and work files in
``benchmarks/results/silverbox_work/``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from cli_timing import forcestate

HERE = Path(__file__).resolve().parent
DEFAULT_DATA = HERE.parent / ".." / "shared" / "data" / "silverbox" / "SNLS80mV.mat"
TEST_SETS = ("arrow", "arrow_no_extrapolation", "multisine_test")
FLOORS_MV = {
    "displacement": {"arrow": 0.45, "arrow_no_extrapolation": 0.3, "multisine_test": 0.3},
    "refined": {"arrow": 0.30, "arrow_no_extrapolation": 0.3, "multisine_test": 0.3},
}
AIM_MV = 0.25


def rms_error(simulated: Path, measured: Path) -> float:
    """RMS free-run displacement error [V] of a simulate output against its test file."""
    sim = np.genfromtxt(simulated, delimiter=",", names=True)["displacement"]
    true = np.genfromtxt(measured, delimiter=",", names=True)["displacement"]
    return float(np.sqrt(np.mean((sim - true) ** 2)))


def errors_of(model: Path, work: Path, names, commands: list) -> dict:
    """RMS error [mV] of a model JSON on the named segment files."""
    out = {}
    for name in names:
        result = work / f"{model.stem}_{name}.csv"
        forcestate(
            "simulate",
            "--model",
            model,
            "--input",
            work / f"{name}.csv",
            "--initial",
            "measured",
            "--out",
            result,
            "--quiet",
            commands=commands,
        )
        out[name] = 1e3 * rms_error(result, work / f"{name}.csv")
    return out


def run(data_path: Path, work: Path, report: Path | None = None) -> dict:
    from forcestate.studies.silverbox import PUBLISHED_RMS_MV, load_silverbox, write_segment
    from forcestate.terms import SHAPE_PARAMETERS

    work.mkdir(parents=True, exist_ok=True)
    data = load_silverbox(data_path)
    for name in ("estimation", *TEST_SETS):
        write_segment(data, name, work / f"{name}.csv")
    estimation = work / "estimation.csv"
    commands, timings = [], {}

    clock = time.perf_counter()
    forcestate(
        "identify",
        estimation,
        "--fit-mass",
        "--terms",
        "auto",
        "--objective",
        "displacement",
        "--json",
        work / "displacement.json",
        "--quiet",
        commands=commands,
    )
    timings["displacement (terms auto)"] = time.perf_counter() - clock
    chosen = json.loads((work / "displacement.json").read_text(encoding="utf-8"))
    terms = ",".join(chosen["terms"])
    shapes = [
        f"{name}={p['value']!r}"
        for name, p in chosen["parameters"].items()
        if name in SHAPE_PARAMETERS
    ]
    same = ["--fit-mass", "--terms", terms, *(x for v in shapes for x in ("--shape", v))]
    timings["equation"] = forcestate(
        "identify",
        estimation,
        *same,
        "--json",
        work / "equation.json",
        "--quiet",
        commands=commands,
    )
    refine = ["--refine", "simulation", "--json", work / "refined.json", "--quiet"]
    if report is not None:
        refine += ["--report", report]
    timings["refined"] = forcestate(
        "identify",
        estimation,
        *same,
        "--objective",
        "displacement",
        *refine,
        commands=commands,
    )
    fits = {}
    for key in ("equation", "displacement", "refined"):
        fits[key] = errors_of(work / f"{key}.json", work, (*TEST_SETS, "estimation"), commands)
    return {
        "data": str(data_path),
        "terms": terms,
        "holdout": [
            (",".join(c["terms"]), 1e3 * c["holdout_rms"]["value"])
            for c in chosen["options"]["holdout"]["candidates"]
        ],
        "shape": shapes,
        "fits_rms_mV": fits,
        "floors_mV": FLOORS_MV,
        "aim_mV": AIM_MV,
        "published_rms_mV": PUBLISHED_RMS_MV,
        "commands": commands,
        "timings_s": timings,
        "load_average": [round(v, 2) for v in os.getloadavg()],
    }


def table(result: dict) -> str:
    columns = (*TEST_SETS, "estimation")
    lines = ["commands (what a user types):", *(f"  {c}" for c in result["commands"]), ""]
    lines.append(
        f"terms chosen by --terms auto on the estimation data: {result['terms']} "
        f"({', '.join(result['shape'])})"
    )
    lines.append("hold-out free run (last 20 % of the estimation record) of the candidates:")
    lines.extend(f"  {rms_mv:.3f} mV  {names}" for names, rms_mv in result["holdout"])
    lines.append("")
    lines.append(f"{'Silverbox free-run RMS [mV]':<34}" + "".join(f"{n:>24}" for n in columns))
    for key, row in result["fits_rms_mV"].items():
        floors = result["floors_mV"].get(key, {})
        cells = []
        for name in columns:
            mark = "" if name not in floors else (" ok" if row[name] <= floors[name] else " >floor")
            cells.append(f"{row[name]:.3f}{mark}")
        lines.append(f"{'forcestate, ' + key:<34}" + "".join(f"{c:>24}" for c in cells))
    for label, values in result["published_rms_mV"].items():
        cells = [f"{values[n]:.2f}" if n in values else "-" for n in columns]
        lines.append(f"{'published ' + label:<34}" + "".join(f"{c:>24}" for c in cells))
    for key, floors in result["floors_mV"].items():
        lines.append(f"floors {key}: " + ", ".join(f"{n} <= {v} mV" for n, v in floors.items()))
    times = ", ".join(f"{k} {v:.1f} s" for k, v in result["timings_s"].items())
    lines.append(f"{times}; load average {' '.join(map(str, result['load_average']))}")
    return "\n".join(lines)


def main(argv=None) -> int:
    from forcestate.io import write_json

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="SNLS80mV.mat")
    parser.add_argument("--report", type=Path, help="HTML report of the refined fit")
    parser.add_argument("--work", type=Path, default=HERE / "results" / "silverbox_work")
    parser.add_argument("--out", type=Path, default=HERE / "results" / "silverbox.json")
    args = parser.parse_args(argv)
    if not args.data.is_file():
        print(f"Silverbox data not found at {args.data}; skipping", file=sys.stderr)
        return 0
    result = run(args.data, args.work, args.report)
    print(table(result))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_json(args.out, result)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
