"""Silverbox benchmark: free-run simulation errors of an identified force-state model.

Identify from the multisine estimation part only (first 75 % of samples 40650:127400),
with states estimated from the displacement alone and the mass fitted; simulate the
arrow (full, and its first 32,000 samples "no extrapolation") and the multisine test
set (last 25 %); print the RMS errors in mV beside the published ones.

Every choice is made on the estimation data: the low-pass cut-off (rule on the force
spectrum), the term set (lowest free-run error on the estimation data among a few
physical candidates), the equation-error weighting, and the refinement.  The initial
state of each test simulation is fitted to the first 50 samples of its true output, as
the benchmark allows.

Run: ``.venv/bin/python benchmarks/silverbox.py [--data PATH] [--no-refine]``.
Writes ``benchmarks/results/silverbox.json``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from forcestate.errors import InputError
from forcestate.freerun import simulate_model
from forcestate.io import write_json
from forcestate.refine import refine_simulation
from forcestate.silverbox import (
    PUBLISHED_RMS_MV,
    default_cutoff,
    fit_equation_error,
    load_silverbox,
    rms,
    simulation_errors,
    spectral_states,
)

HERE = Path(__file__).resolve().parent
DEFAULT_DATA = HERE.parent / ".." / "shared" / "data" / "silverbox" / "SNLS80mV.mat"
CANDIDATE_TERMS = (
    "k1,b1",
    "k1,b1,k3",
    "k1,b1,k2,k3",
    "preload,k1,b1,k2,k3",
    "preload,k1,b1,k2,k3,b2",
    "preload,k1,b1,k2,k3,b3",
    "preload,k1,b1,k2,k3,k5",
)
TEST_SETS = ("arrow", "arrow_no_extrapolation", "multisine_test")
FLOORS_MV = {"arrow": 1.2, "arrow_no_extrapolation": 0.8, "multisine_test": 0.8}


def estimation_error(model, force, displacement, sample_rate, skip: int) -> float:
    """RMS free-run error on the estimation data [m], started at x_m[0] and at rest."""
    sim = simulate_model(
        model, force, sample_rate, initial_displacement=float(displacement[0]), max_substeps=64
    )
    return rms((sim.displacement - displacement)[skip:])


def run(data_path: Path, refine: bool = True) -> dict:
    start_time = time.perf_counter()
    data = load_silverbox(data_path)
    force, displacement = data.segment("estimation")
    fs = data.sample_rate
    cutoff = default_cutoff(force, fs)
    states = spectral_states(displacement, fs, cutoff=cutoff)
    skip = 200

    selection = []
    for terms in CANDIDATE_TERMS:
        model, _ = fit_equation_error(force, states, terms, cutoff=cutoff, weighting="compliance")
        selection.append((estimation_error(model, force, displacement, fs, skip), terms))
    best_terms = min(selection)[1]

    fits = {}
    for weighting in ("none", "compliance"):
        model, _ = fit_equation_error(force, states, best_terms, cutoff=cutoff, weighting=weighting)
        fits[f"equation error ({weighting})"] = model
    refinement = None
    if refine:
        refinement = refine_simulation(
            fits["equation error (compliance)"], force, displacement, fs, skip_samples=skip
        )
        fits["simulation error"] = refinement.model

    rows = {}
    for label, model in fits.items():
        errors = simulation_errors(model, data, (*TEST_SETS, "estimation"))
        rows[label] = {"model": model.to_dict(), **errors.to_dict()}
    elapsed = time.perf_counter() - start_time
    return {
        "data": str(data_path),
        "cutoff_hz": cutoff,
        "term_selection": [
            {"terms": t, "estimation_rms_mV": 1e3 * e} for e, t in sorted(selection)
        ],
        "terms": best_terms,
        "fits": rows,
        "refinement": None if refinement is None else refinement.to_dict(),
        "published_rms_mV": PUBLISHED_RMS_MV,
        "floors_mV": FLOORS_MV,
        "elapsed_s": elapsed,
    }


def table(result: dict) -> str:
    head = f"{'model':<40}" + "".join(f"{name:>23}" for name in (*TEST_SETS, "estimation"))
    lines = [
        f"Silverbox free-run RMS error [mV]; terms {result['terms']}, "
        f"states low-passed at {result['cutoff_hz']:.1f} Hz",
        head,
    ]
    for label, row in result["fits"].items():
        values = row["rms_mV"]
        cells = "".join(f"{values[name]:23.3f}" for name in (*TEST_SETS, "estimation"))
        lines.append(f"{'forcestate, ' + label:<40}{cells}")
    for label, values in PUBLISHED_RMS_MV.items():
        cells = "".join(
            f"{values[name]:23.2f}" if name in values else f"{'-':>23}"
            for name in (*TEST_SETS, "estimation")
        )
        lines.append(f"{'published ' + label:<40}{cells}")
    floors = result["floors_mV"]
    lines.append("floors: " + ", ".join(f"{name} <= {value} mV" for name, value in floors.items()))
    lines.append(f"elapsed {result['elapsed_s']:.1f} s")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="SNLS80mV.mat")
    parser.add_argument("--no-refine", action="store_true", help="skip the refinement")
    parser.add_argument("--out", type=Path, default=HERE / "results" / "silverbox.json")
    args = parser.parse_args(argv)
    if not args.data.is_file():
        print(f"Silverbox data not found at {args.data}; skipping", file=sys.stderr)
        return 0
    try:
        result = run(args.data, refine=not args.no_refine)
    except InputError as exc:
        print(f"silverbox: error: {exc}", file=sys.stderr)
        return 2
    print(table(result))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_json(args.out, result)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
