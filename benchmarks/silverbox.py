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

What the rows mean
------------------
- *equation error, plain*: F = M x'' + sum c_j phi_j(x, x') solved by ordinary (column-
  scaled) linear least squares on the spectral states: every sample's force residual
  weighted equally.  This is the paper's fit with the mass as one more coefficient.
- *equation error, compliance-weighted*: the same linear least-squares equation, every
  column and the force filtered by the compliance 1 / (M (jw)^2 + b1 jw + k1) of the
  previous pass (3 refits, Steiglitz-McBride), so the residual approximates the
  displacement error.  Still a linear equation-error fit, no simulation inside.  This is
  the fit that meets the issue's 1.2 mV floor; the plain one does not (see the table).
- *simulation error*: ``identify --refine simulation`` started from the compliance-
  weighted fit: the free-run displacement error on the estimation data minimised over
  the mass and every coefficient (``scipy.optimize.least_squares``).

Term selection (issue 4)
------------------------
The stepwise BIC selection of :mod:`forcestate.fit.selection` (as ``--terms auto
--fit-mass``) runs on the estimation data over the library without shape-parameter terms
(their 1-D searches cost about 20 s more at load 5 on 2 cores, too much for a 60 s
budget under load; ``--full-library`` runs them, and also picks a hardening k3)
and is reported as its own row: the chosen set and its cubic stiffness k3.

Run: ``.venv/bin/python benchmarks/silverbox.py [--data PATH] [--no-refine]
[--report OUT.html] [--full-library]``.  Writes ``benchmarks/results/silverbox.json``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

from forcestate.errors import InputError
from forcestate.freerun import simulate_model
from forcestate.io import write_json
from forcestate.refine import refine_simulation
from forcestate.studies.silverbox import (
    PUBLISHED_RMS_MV,
    default_cutoff,
    fit_equation_error,
    load_silverbox,
    rms,
    select_silverbox_terms,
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
SELECTION_LIBRARY = "preload,k1,k2,k3,k4,k5,b1,b2,b3,f_f,g,f_f_pos,f_f_neg"
SELECTION_STRIDE = 4
REFINE_SUBSTEPS = 8
TEST_SETS = ("arrow", "arrow_no_extrapolation", "multisine_test")
LABELS = {
    "plain": "equation error, plain",
    "compliance": "equation error, compliance-weighted",
    "simulation": "simulation error (refined)",
}
MEANINGS = {
    "plain": "ordinary least squares on the force residual F - M x'' - F_T (paper's fit)",
    "compliance": "same linear fit, residual filtered by the linear compliance (3 refits)",
    "simulation": "free-run displacement error minimised, started from the weighted fit",
}
FLOORS_MV = {"arrow": 1.2, "arrow_no_extrapolation": 0.8, "multisine_test": 0.8}


def estimation_error(model, force, displacement, sample_rate, skip: int) -> float:
    """RMS free-run error on the estimation data [m], started at x_m[0] and at rest."""
    sim = simulate_model(
        model,
        force,
        sample_rate,
        initial_displacement=float(displacement[0]),
        min_substeps=REFINE_SUBSTEPS,
        max_substeps=REFINE_SUBSTEPS,
    )
    return rms((sim.displacement - displacement)[skip:])


def _load() -> list:
    return [round(value, 2) for value in os.getloadavg()]


def run(data_path: Path, refine: bool = True, full_library: bool = False) -> tuple:
    """Run the benchmark; returns (result dict, objects for the report)."""
    start_time = time.perf_counter()
    timings = {}

    def lap(name, since):
        timings[name] = time.perf_counter() - since
        return time.perf_counter()

    clock = time.perf_counter()
    data = load_silverbox(data_path)
    force, displacement = data.segment("estimation")
    fs = data.sample_rate
    cutoff = default_cutoff(force, fs)
    states = spectral_states(displacement, fs, cutoff=cutoff)
    skip = 200
    clock = lap("load and states", clock)

    auto = select_silverbox_terms(
        force,
        states,
        cutoff=cutoff,
        stride=SELECTION_STRIDE,
        library=None if full_library else SELECTION_LIBRARY,
    )
    auto_model, _ = fit_equation_error(force, states, auto.terms, cutoff=cutoff, shape=auto.shape)
    clock = lap("term selection (BIC)", clock)

    selection = []
    for terms in CANDIDATE_TERMS:
        model, _ = fit_equation_error(force, states, terms, cutoff=cutoff, weighting="compliance")
        selection.append((estimation_error(model, force, displacement, fs, skip), terms))
    best_terms = min(selection)[1]
    clock = lap("candidate term sets", clock)

    fits, statistics = {}, {}
    for weighting, key in (("none", "plain"), ("compliance", "compliance")):
        model, stats = fit_equation_error(
            force, states, best_terms, cutoff=cutoff, weighting=weighting
        )
        fits[key], statistics[key] = model, stats
    clock = lap("equation-error fits", clock)
    refinement = None
    if refine:
        refinement = refine_simulation(
            fits["compliance"],
            force,
            displacement,
            fs,
            skip_samples=skip,
            substeps=REFINE_SUBSTEPS,
        )
        fits["simulation"] = refinement.model
        clock = lap("refinement", clock)

    rows = {}
    for key, model in fits.items():
        errors = simulation_errors(model, data, (*TEST_SETS, "estimation"))
        rows[LABELS[key]] = {"fit": key, "meaning": MEANINGS[key], "model": model.to_dict()}
        rows[LABELS[key]].update(errors.to_dict())
    lap("test-set simulations", clock)
    auto_values = {name: p.value for name, p in auto_model.parameters.items()}
    result = {
        "data": str(data_path),
        "cutoff_hz": cutoff,
        "auto_terms": {
            "library": list(auto.library),
            "stride": SELECTION_STRIDE,
            "chosen": list(auto.terms),
            "k3": auto_values.get("k3"),
            "mass": auto_model.mass.value,
            "parameters": auto_values,
            "selection": auto.to_dict(),
        },
        "term_selection": [
            {"terms": t, "estimation_rms_mV": 1e3 * e} for e, t in sorted(selection)
        ],
        "terms": best_terms,
        "fits": rows,
        "refinement": None if refinement is None else refinement.to_dict(),
        "published_rms_mV": PUBLISHED_RMS_MV,
        "floors_mV": FLOORS_MV,
        "timings_s": timings,
        "elapsed_s": time.perf_counter() - start_time,
        "load_average": _load(),
    }
    context = {
        "data": data,
        "states": states,
        "fits": fits,
        "statistics": statistics,
        "refinement": refinement,
        "auto": auto,
    }
    return result, context


COLUMNS = (*TEST_SETS, "estimation")


def _cell(value: float, name: str) -> str:
    floor = FLOORS_MV.get(name)
    mark = "" if floor is None else (" ok" if value <= floor else " >floor")
    return f"{value:.3f}{mark}"


def result_rows(result: dict) -> list:
    """(label, cells...) of the free-run table: our fits, then the published ones."""
    rows = []
    for label, row in result["fits"].items():
        rows.append(("forcestate, " + label, *(_cell(row["rms_mV"][n], n) for n in COLUMNS)))
    for label, values in PUBLISHED_RMS_MV.items():
        rows.append(
            ("published " + label, *(f"{values[n]:.2f}" if n in values else "-" for n in COLUMNS))
        )
    return rows


def table(result: dict) -> str:
    width = 46
    head = f"{'model':<{width}}" + "".join(f"{name:>24}" for name in COLUMNS)
    lines = [
        f"Silverbox free-run RMS error [mV]; terms {result['terms']} (lowest free-run error "
        f"on the estimation data), states low-passed at {result['cutoff_hz']:.1f} Hz",
        head,
    ]
    for label, *cells in result_rows(result):
        lines.append(f"{label:<{width}}" + "".join(f"{c:>24}" for c in cells))
    floors = result["floors_mV"]
    lines.append(
        "floors (ok / >floor marked): "
        + ", ".join(f"{name} <= {value} mV" for name, value in floors.items())
        + "; the 1.2 mV arrow floor is the equation-error fit's"
    )
    lines.append("rows:")
    for label, row in result["fits"].items():
        lines.append(f"  {label}: {row['meaning']}")
    auto = result["auto_terms"]
    k3 = auto["k3"]
    lines.append(
        f"term selection (issue 4, stepwise BIC with the mass fitted, every "
        f"{auto['stride']}th sample, library {','.join(auto['library'])}):"
    )
    lines.append(
        f"  chosen {','.join(auto['chosen'])}; k3 = "
        + (
            "not chosen"
            if k3 is None
            else f"{k3:.4g} N/m^3 ({'hardening' if k3 > 0 else 'softening'})"
        )
        + f"; M = {auto['mass']:.4g} kg"
    )
    times = ", ".join(f"{name} {value:.1f} s" for name, value in result["timings_s"].items())
    lines.append(
        f"elapsed {result['elapsed_s']:.1f} s ({times}); load average "
        f"{' '.join(str(v) for v in result['load_average'])} on {os.cpu_count()} cores"
    )
    return "\n".join(lines)


def free_run_figure(context: dict):
    """Measured arrow output and the free-run error of each fit against time."""
    from matplotlib.figure import Figure

    from forcestate.studies.silverbox import INITIAL_SAMPLES

    data = context["data"]
    force, measured = data.segment("arrow")
    time_axis = data.segments["arrow"][0] / data.sample_rate + (
        np.arange(measured.size) / data.sample_rate
    )
    figure = Figure(figsize=(10, 6), layout="constrained")
    top, bottom = figure.subplots(2, 1, sharex=True)
    top.plot(time_axis, 1e3 * measured, lw=0.5, color="0.3")
    top.set_ylabel("measured output y [mV]")
    top.set_title("Silverbox arrow (test): measured output and free-run errors")
    for key, model in context["fits"].items():
        sim = simulate_model(
            model,
            force,
            data.sample_rate,
            initial="measured",
            measured_displacement=measured,
            initial_samples=INITIAL_SAMPLES,
        )
        error = 1e3 * (sim.displacement - measured)
        bottom.plot(
            time_axis, error, lw=0.5, alpha=0.8, label=f"{LABELS[key]} (RMS {rms(error):.3f} mV)"
        )
    bottom.set_xlabel("time [s]")
    bottom.set_ylabel("free-run error [mV]")
    bottom.legend(loc="upper left", fontsize=8)
    return figure


def write_benchmark_report(path: Path, result: dict, context: dict) -> Path:
    """The Silverbox report: map, Fig. 10-style reconstruction, free-run table.

    The identification shown is the compliance-weighted equation-error fit (its map
    uses that fit's mass); the refined parameters are in the refinement section.
    """
    from forcestate.report import Section, write_report
    from forcestate.studies.silverbox import silverbox_identification

    force, _ = context["data"].segment("estimation")
    identification = silverbox_identification(
        force,
        context["states"],
        context["fits"]["compliance"],
        context["statistics"]["compliance"],
        cutoff=result["cutoff_hz"],
    )
    header = ("model", *(f"{name} [mV]" for name in COLUMNS))
    sections = [
        Section(
            "Free-run results",
            table=(header, result_rows(result)),
            text="\n".join(table(result).splitlines()[-8:]),
        ),
        Section(
            "What the rows mean",
            text="\n".join(f"{LABELS[k]}: {MEANINGS[k]}" for k in context["fits"]),
        ),
        Section("Term selection (stepwise BIC, mass fitted)", text=context["auto"].summary()),
    ]
    if context["refinement"] is not None:
        sections.append(
            Section("Simulation-error refinement", text=context["refinement"].summary())
        )
    figures = {"free_run_arrow": ("Free-run simulation of the arrow.", free_run_figure(context))}
    return write_report(
        path,
        identification=identification,
        title="Silverbox benchmark: force-state map and free-run simulation",
        intro=(
            "Identified from the multisine estimation part only, states from the "
            "displacement alone, mass fitted.  Map and reconstruction: compliance-weighted "
            "equation-error fit."
        ),
        extra_sections=sections,
        figures=figures,
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="SNLS80mV.mat")
    parser.add_argument("--no-refine", action="store_true", help="skip the refinement")
    parser.add_argument("--report", type=Path, help="write a self-contained HTML report")
    parser.add_argument(
        "--full-library", action="store_true", help="term selection over the whole library"
    )
    parser.add_argument("--out", type=Path, default=HERE / "results" / "silverbox.json")
    args = parser.parse_args(argv)
    if not args.data.is_file():
        print(f"Silverbox data not found at {args.data}; skipping", file=sys.stderr)
        return 0
    try:
        result, context = run(args.data, refine=not args.no_refine, full_library=args.full_library)
        print(table(result))
        args.out.parent.mkdir(parents=True, exist_ok=True)
        write_json(args.out, result)
        print(f"wrote {args.out}")
        if args.report is not None:
            clock = time.perf_counter()
            write_benchmark_report(args.report, result, context)
            print(f"wrote {args.report} in {time.perf_counter() - clock:.1f} s")
    except InputError as exc:
        print(f"silverbox: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
