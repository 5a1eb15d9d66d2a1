"""The paper's figures reproduced by simulation and identification, as one HTML report.

Four joints, each simulated under the modulated sine (100 samples per carrier cycle, 200 for
Fig. 10; quantised to 1 part in 40,000 of full scale) and identified through the
pipeline from force, acceleration and displacement:

* Fig. 1 - an ideal linear spring-damper: an inclined plane;
* Fig. 2 - a deadband spring with Coulomb friction: a flat floor inside the
  deadband, a step at zero velocity;
* Fig. 4 - the Table 1 cubic spring (damping below 1 % of critical);
* Fig. 10 - a joint with linear and cubic springs, Coulomb friction and viscous
  damping, rebuilt family by family in the force-displacement plane.
"""

from __future__ import annotations

import html
from dataclasses import dataclass, field
from pathlib import Path

from forcestate.excitation import modulated_sine
from forcestate.pipeline import identify
from forcestate.simulate import measure, simulate
from forcestate.studies.table1 import StudySetup


@dataclass(frozen=True)
class DemoCase:
    """One simulated joint of the demo report (SI units)."""

    key: str
    heading: str
    description: str
    truth: dict[str, float]
    mass: float
    frequency: float
    amplitude: float
    cycles: int = 60
    samples_per_cycle: int = 100
    shape: dict[str, float] = field(default_factory=dict)


def demo_cases() -> tuple:
    """The four joints of the demo report, in paper order."""
    cubic = StudySetup()
    return (
        DemoCase(
            "fig1",
            "Fig. 1: linear spring-damper",
            "K = 1e5 N/m, B = 316 N s/m (half of critical), M = 1 kg, forced at 16 Hz. "
            "The map is an inclined plane: its slope along x is K, along x' it is B.",
            {"k1": 1.0e5, "b1": 316.0},
            1.0,
            16.0,
            100.0,
        ),
        DemoCase(
            "fig2",
            "Fig. 2: deadband spring with Coulomb friction",
            "k_db = 1e5 N/m outside |x| < x_db = 0.4 mm, F_F = 5 N, M = 0.9 kg, 10 Hz, "
            "120 cycles. "
            "Inside the deadband only friction acts (two flat levels, +F_F and -F_F); "
            "outside, the spring slopes start; the step at x' = 0 is the friction.",
            {"k_db": 1.0e5, "f_f": 5.0},
            0.9,
            10.0,
            40.0,
            cycles=120,
            shape={"x_db": 4.0e-4},
        ),
        DemoCase(
            "fig4",
            "Fig. 4: cubic spring",
            "The Table 1 joint with K_rel = 1: K = 1e5 N/m, K3 = 2e10 N/m^3, 0.5 % of "
            "critical damping, M = 1 kg, forced at one sixth of the natural frequency. "
            "The cubic bend along x is plain; the damping is too small to see.",
            {"k1": cubic.stiffness, "b1": cubic.damping, "k3": cubic.cubic_base},
            cubic.mass,
            cubic.input_frequency,
            cubic.force_amplitude,
        ),
        DemoCase(
            "fig10",
            "Fig. 10: cubic spring, friction and damping",
            "K = 5e4 N/m, K3 = 5e10 N/m^3, F_F = 8 N, B = 80 N s/m, M = 0.9 kg, 10 Hz. "
            "The force-displacement projection is rebuilt family by family: springs, "
            "then friction (the hysteresis step where the velocity changes sign), then "
            "damping.",
            {"k1": 5.0e4, "k3": 5.0e10, "f_f": 8.0, "b1": 80.0},
            0.9,
            10.0,
            100.0,
            samples_per_cycle=200,
        ),
    )


def run_case(case: DemoCase):
    """Simulate and identify one demo joint; returns the Identification."""
    excitation = modulated_sine(
        case.frequency, case.amplitude, case.cycles, case.samples_per_cycle * case.frequency
    )
    simulation = simulate(
        {**case.truth, **case.shape}, case.mass, excitation.force, excitation.sample_rate
    )
    recording = measure(simulation, resolution=1.0 / 40000.0)
    return identify(recording, mass=case.mass, terms=tuple(case.truth), shape=case.shape)


def _comparison_rows(case: DemoCase, result) -> list:
    values = result.model.values()
    rows = []
    for name, true in {**case.truth, **case.shape}.items():
        p = result.model.parameters[name]
        error = "given" if p.fixed else f"{100 * (values[name] / true - 1):+.3f} %"
        rows.append((name, float(true), float(values[name]), p.unit, error))
    return rows


def demo_report(out_dir, *, extra_sections=(), quiet: bool = True, write_pngs: bool = True) -> Path:
    """Simulate the paper's example joints and write ``out_dir/report.html``.

    Parameters
    ----------
    out_dir : path
        Output folder (created when missing).  ``report.html`` goes there and,
        with ``write_pngs``, every figure as ``figures/<name>.png``.
    extra_sections : iterable
        More report sections (e.g. the Table 1 reproduction), appended at the end.
    quiet : bool
        No progress bar.
    write_pngs : bool
        Also write the figures as PNG files.

    Returns
    -------
    pathlib.Path
        The report written.
    """
    from forcestate import plots
    from forcestate.io.atomic import ensure_folder
    from forcestate.plots._data import display_map
    from forcestate.progress import progress
    from forcestate.report import Html, Section, identification_sections, write_report

    out = ensure_folder(Path(out_dir))
    sections, surfaces, all_figures = [], {}, {}
    cases = demo_cases()
    for case in progress(cases, desc="demo figures", unit="joint", quiet=quiet):
        result = run_case(case)
        shown = display_map(result)
        surfaces[case.heading] = shown
        figures = {f"{case.key}_map": (case.heading, plots.map_surface(shown, title=case.heading))}
        if case.key == "fig2":
            figures["fig2_map_image"] = (
                "The deadband map from above, with the samples per cell.",
                plots.map_image(shown, title=case.heading),
            )
        if case.key == "fig10":
            figures["fig10_reconstruction"] = (
                "Force-displacement projection: measured, then springs, + friction, "
                "+ damping (cf. Fig. 10).",
                plots.reconstruction(result),
            )
            for stem, item in plots.identification_figures(result).items():
                if stem not in ("map_surface", "reconstruction"):
                    figures[f"fig10_{stem}"] = item
        table = (("term", "true", "identified", "unit", "error"), _comparison_rows(case, result))
        sections.append(
            Section(
                case.heading,
                html=Html(f"<p>{html.escape(case.description)}</p>"),
                table=table,
                figures=figures,
            )
        )
        if case.key == "fig10":
            sections += identification_sections(result, prefix="Fig. 10 joint: ")
        all_figures.update(figures)
    if write_pngs:
        plots.save_figures(all_figures, out / "figures")
    path = write_report(
        out / "report.html",
        title="forcestate demo: the figures of Crawley & O'Donnell (1987)",
        intro=(
            "Each joint below is simulated (quantised to 1 part in 40,000 of full scale, "
            "no other noise) and identified from force, acceleration and displacement "
            "through the estimation filter; the true velocity is never used.  Maps bin "
            "every settled sample; holes (cells with too few samples) are left open."
        ),
        extra_sections=[*sections, *extra_sections],
        surfaces=surfaces,
    )
    for item in all_figures.values():
        item[1].clear()
    return path
