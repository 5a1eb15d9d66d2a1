"""The ``forcestate`` command line: parse, call, write.  No numerics here.

Every user error is an :class:`~forcestate.errors.InputError`, printed as one
line on stderr with exit code 2.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

from forcestate.cli_checks import (
    CHUNK,
    FINITE,
    FRACTION_OPEN,
    MASS,
    NON_NEGATIVE,
    PLAN_DISPLACEMENT,
    PLAN_MASS,
    PLAN_STIFFNESS,
    POSITIVE,
    PROBABILITY,
    SEED,
    Terminated,
    shape_values,
    with_passivity_warnings,
)
from forcestate.cli_stream import (
    add_batch_parser,
    add_fit_options,
    identify_chunked,
    key_values,
    observer_options,
    streams_automatically,
    streams_loaded,
)
from forcestate.errors import InputError


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors and exit code 2; ranged types show their range."""

    def error(self, message):
        raise InputError(f"{self.prog}: {message}")

    def add_argument(self, *names, **options):
        kind = options.get("type")
        if hasattr(kind, "describe") and options.get("help"):
            options["help"] = f"{options['help']}; allowed: {kind.describe()}"
        return super().add_argument(*names, **options)


def _write_recording(path: Path, recording, extra: dict | None = None) -> None:
    import numpy as np

    from forcestate.io.atomic import atomic_write_bytes, write_csv_rows

    columns = {"time": recording.time}
    columns.update({role.value: ch.data for role, ch in recording.channels.items()})
    columns.update(extra or {})
    if path.suffix.lower() == ".npz":
        import io

        buffer = io.BytesIO()
        np.savez(buffer, **columns)
        atomic_write_bytes(path, buffer.getvalue())
    elif path.suffix.lower() in (".h5", ".hdf5"):
        from forcestate.io.hdf5 import streaming_layout_bytes

        atomic_write_bytes(path, streaming_layout_bytes(columns, recording.sample_rate))
    else:
        write_csv_rows(path, list(columns), zip(*columns.values(), strict=True))


def _simulate_model(args) -> int:
    from forcestate.freerun import simulate_model
    from forcestate.io.atomic import write_csv_rows
    from forcestate.io.forcefile import read_force_file
    from forcestate.model import load_model

    if not args.input:
        raise InputError("--model needs --input FORCE_FILE")
    model, _ = load_model(args.model)
    force, rate, measured = read_force_file(args.input, sample_rate=args.sample_rate)
    initial = (args.initial or "rest").strip()
    options = {"initial": "rest"}
    if initial == "measured":
        if measured is None:
            raise InputError("--initial measured needs a displacement column", source=args.input)
        options = {"initial": "measured", "measured_displacement": measured}
    elif initial != "rest":
        try:
            x0, v0 = (float(v) for v in initial.split(","))
        except ValueError:
            raise InputError("--initial must be rest, measured or X0,V0 (m, m/s)") from None
        if not np.isfinite([x0, v0]).all():
            raise InputError(f"--initial {initial}: X0 and V0 must be finite")
        options = {"initial_displacement": x0, "initial_velocity": v0}
    sim = simulate_model(model, force, rate, **options)
    columns = {
        "time": sim.time,
        "force": sim.force,
        "displacement": sim.displacement,
        "velocity": sim.velocity,
        "acceleration": sim.acceleration,
    }
    write_csv_rows(args.out, list(columns), zip(*columns.values(), strict=True))
    if not args.quiet:
        print(f"simulated {force.size} samples at {rate:g} Hz; wrote {args.out}")
    return 0


def cmd_simulate(args) -> int:
    from forcestate.cli_checks import check_simulated_samples
    from forcestate.excitation import modulated_sine, sine_sweep
    from forcestate.model import check_shape_value
    from forcestate.simulate import measure, simulate
    from forcestate.terms import SHAPE_PARAMETERS, split_parameters

    if args.model:
        return _simulate_model(args)
    missing = [
        flag
        for flag, value in (
            ("--mass", args.mass),
            ("--frequency", args.frequency),
            ("--amplitude", args.amplitude),
        )
        if value is None
    ]
    if missing:
        raise InputError(
            f"give --model RESULT.json --input FORCE_FILE, or {', '.join(missing)} "
            "with --term NAME=VALUE"
        )
    parameters = key_values(args.term, "--term")
    split_parameters(parameters)
    for name, value in parameters.items():
        if name in SHAPE_PARAMETERS:
            check_shape_value(name, value, source="--term")
    if not parameters:
        raise InputError("give at least one --term NAME=VALUE")
    rate = args.sample_rate or 100.0 * args.frequency
    check_simulated_samples(args.cycles / args.frequency * rate, "--cycles with --sample-rate")
    if args.sweep_start is not None:
        excitation = sine_sweep(
            args.sweep_start, args.frequency, args.amplitude, args.cycles / args.frequency, rate
        )
    else:
        excitation = modulated_sine(args.frequency, args.amplitude, args.cycles, rate)
    sim = simulate(
        parameters,
        args.mass,
        excitation.force,
        excitation.sample_rate,
        friction_velocity=args.friction_velocity,
    )
    roles = ["force", "acceleration", "displacement"] + (["velocity"] if args.velocity else [])
    noisy = {role: args.noise for role in roles} if args.noise else {}
    bias = {"acceleration": args.bias} if args.bias else {}
    recording = measure(
        sim,
        roles=tuple(roles),
        noise=noisy,
        bias=bias,
        resolution=args.resolution,
        rng=np.random.default_rng(args.seed),
    )
    _write_recording(Path(args.out), recording)
    if not args.quiet:
        print(f"wrote {recording.n_samples} samples at {rate:g} Hz to {args.out}")
    return 0


def _identify_records(args) -> int:
    """``identify A B C``: one model fitted jointly over the records."""
    from forcestate.io import read_recording, write_json
    from forcestate.io.options import input_options
    from forcestate.io.provenance import file_record
    from forcestate.multirecord import identify_joint

    refused = [
        (args.chunk_size is not None or args.dask is not None, "--chunk-size/--dask"),
        (args.refine is not None, "--refine"),
        (args.map_csv is not None, "--map-csv"),
        (args.fit_on != "samples", "--fit-on map"),
        (args.observer_gains is not None, "--observer-gains"),
        (args.objective != "equation", "--objective displacement"),
        (args.estimator == "spectral", "--estimator spectral"),
    ]
    for bad, flag in refused:
        if bad:
            raise InputError(f"{flag} is not available with several records (one joint fit)")
    if (args.mass is None) == (not args.fit_mass):
        raise InputError("give --mass KG, or --fit-mass to identify the mass")
    recordings = [read_recording(path, **input_options(args)) for path in args.data]
    terms = args.terms.strip()
    result = identify_joint(
        recordings,
        mass=args.mass,
        fit_mass=args.fit_mass,
        terms=terms if terms == "auto" else [t.strip() for t in terms.split(",") if t.strip()],
        shape=key_values(args.shape, "--shape"),
        estimator=args.estimator or "smoother",
        sign_velocity_fraction=args.sign_velocity_fraction,
        map_bins=(args.bins, args.bins),
    )
    if args.json:
        inputs = [file_record(path, "data") for path in args.data]
        if args.channel_map:
            inputs.append(file_record(args.channel_map, "channel_map"))
        write_json(args.json, {**result.to_dict(), "inputs": inputs})
    if args.plots:
        from forcestate.plots import identification_figures, save_figures

        figures = {}
        for k, record in enumerate(result.records):
            for stem, item in identification_figures(record).items():
                figures[f"record{k + 1}_{stem}"] = item
        save_figures(figures, args.plots, ("png", args.plot_format))
    if args.report:
        from forcestate.report import Section, identification_sections, write_report

        sections = [Section("Joint model and term selection", text=result.summary())]
        figures = {}
        for k, (path, record) in enumerate(zip(args.data, result.records, strict=True)):
            sections += identification_sections(record, prefix=f"record {k + 1} ({path}): ")
            from forcestate.plots import identification_figures

            for stem, (caption, figure) in identification_figures(record).items():
                figures[f"record{k + 1}_{stem}"] = (f"record {k + 1}: {caption}", figure)
        write_report(
            args.report,
            title="Force-state identification report (joint fit of several records)",
            extra_sections=sections,
            figures=figures,
            surfaces={f"record {k + 1}": r.force_map for k, r in enumerate(result.records)},
        )
    if not args.quiet:
        print(result.summary())
    return 0


def cmd_identify(args) -> int:
    from forcestate.io import read_recording, write_csv_rows, write_json
    from forcestate.io.options import input_files, input_options
    from forcestate.pipeline import identify

    if len(args.data) > 1:
        return _identify_records(args)
    args.data = args.data[0]
    in_memory = args.objective == "displacement" or args.estimator == "spectral"
    if in_memory and (args.chunk_size is not None or args.dask is not None):
        raise InputError(
            "--objective displacement and --estimator spectral run in memory; "
            "drop --chunk-size/--dask"
        )
    if args.estimator is None and args.objective == "equation":
        args.estimator = "smoother"
    if args.chunk_size is not None or args.dask is not None:
        return identify_chunked(args)
    if not in_memory and streams_automatically(args):
        return identify_chunked(args, automatic=True)
    recording = read_recording(args.data, **input_options(args))
    if args.mass is None and not args.fit_mass:
        raise InputError("give --mass KG, or --fit-mass to identify the mass")
    if not in_memory and streams_loaded(args, recording):
        return identify_chunked(args, automatic=True, recording=recording)
    result = identify(
        recording,
        mass=args.mass,
        fit_mass=args.fit_mass,
        terms=args.terms,
        shape=shape_values(args),
        estimator=args.estimator,
        estimator_options=observer_options(args),
        fit_on=args.fit_on,
        map_bins=(args.bins, args.bins),
        sign_velocity_fraction=args.sign_velocity_fraction,
        objective=args.objective,
    )
    result = with_passivity_warnings(result)
    refinement = None
    if args.refine == "simulation":
        from forcestate.refine import refine_simulation

        if recording.displacement is None:
            raise InputError("--refine simulation needs a displacement channel")
        refinement = refine_simulation(
            result.model, recording.force, recording.displacement, recording.sample_rate
        )
    if args.json:
        extra = {} if refinement is None else {"refinement": refinement.to_dict()}
        if refinement is not None:
            extra.update(refinement.model.to_dict())
        write_json(args.json, {**result.to_dict(), **extra, "inputs": input_files(args)})
    if args.map_csv:
        write_csv_rows(
            args.map_csv,
            [
                "displacement",
                "velocity",
                "count",
                "mean_transmitted_force",
                "std_transmitted_force",
                "hole",
            ],
            result.force_map.to_rows(),
        )
    if args.plots:
        from forcestate.plots import identification_figures, save_figures

        save_figures(identification_figures(result), args.plots, ("png", args.plot_format))
    if args.report:
        from forcestate.report import Section, write_report

        extra = (
            []
            if result.selection is None
            else [Section("Term selection", text=result.selection.summary())]
        )
        write_report(args.report, identification=result, extra_sections=extra)
    if not args.quiet:
        print(result.summary())
        if refinement is not None:
            print("\n" + refinement.summary())
    return 0


def cmd_reconstruct(args) -> int:
    from forcestate.io import read_recording, write_csv_rows, write_json
    from forcestate.io.options import input_files, input_options
    from forcestate.model import load_model
    from forcestate.reconstruct import reconstruct

    model, saved = load_model(args.model)
    recording = read_recording(args.data, **input_options(args))
    estimator = args.estimator or (saved.get("options") or {}).get("estimator") or "observer"
    result = reconstruct(model, recording, estimator=estimator, identified_ranges=saved.get("map"))
    if args.json:
        inputs = input_files(args, ("model", args.model))
        write_json(args.json, {**result.to_dict(), "inputs": inputs})
    if args.out:
        series = result.series()
        write_csv_rows(args.out, list(series), zip(*series.values(), strict=True))
    if not args.quiet:
        print(result.summary())
    return 0


def cmd_plan(args) -> int:
    from forcestate.io import write_json
    from forcestate.planning import plan_test

    plan = plan_test(args.mass, args.stiffness, args.max_displacement)
    if args.json:
        write_json(args.json, plan.to_dict())
    if not args.quiet:
        print(plan.summary())
    return 0


def cmd_demo(args) -> int:
    from forcestate.io import atomic_write_text, write_json
    from forcestate.io.atomic import ensure_folder
    from forcestate.studies.table1 import holdout_study, table1_study

    out = ensure_folder(Path(args.out))
    tables = {
        name: table1_study(estimator=name, quiet=args.quiet) for name in ("observer", "smoother")
    }
    holdout = holdout_study(seed=args.seed)
    text = "\n\n".join([*(t.summary() for t in tables.values()), holdout.summary()]) + "\n"
    atomic_write_text(out / "table1.txt", text)
    write_json(
        out / "table1.json",
        {"table1": {name: t.to_dict() for name, t in tables.items()}, "holdout": holdout.to_dict()},
    )
    from forcestate.report import Section
    from forcestate.studies.figures import demo_report

    demo_report(
        out, extra_sections=[Section("Table 1 and the noisy joint", text=text)], quiet=args.quiet
    )
    if not args.quiet:
        print(text)
        print(f"results written to {out}/ (report: {out / 'report.html'})")
    return 0


def cmd_memory(args) -> int:
    from forcestate.cli_checks import duplicate_warnings, warn
    from forcestate.io import atomic_write_text, read_recording, write_json
    from forcestate.io.options import input_options
    from forcestate.memory import analyse_memory, memory_report_html

    if (args.mass is None) == (not args.fit_mass):
        raise InputError("give exactly one of --mass KG and --fit-mass")
    if len(args.data) == 1:
        warn(
            [
                "memory: a single record cannot show memory (give tests at several "
                "frequencies or amplitudes); the answer 'no memory' means nothing here"
            ]
        )
    warn(duplicate_warnings(args.data, "memory"))
    options = {
        "mass": None if args.fit_mass else args.mass,
        "estimator": args.estimator,
        "significance": args.significance,
        "quiet": args.quiet,
    }
    if args.dask is None:
        recordings = [read_recording(path, **input_options(args)) for path in args.data]
        result = analyse_memory(recordings, **options)
    else:  # every file read and its states estimated in its own task
        from forcestate.stream.distributed import connect, map_tasks

        with connect(args.dask or None):
            jobs = [(path,) for path in args.data]
            recordings = map_tasks(read_recording, jobs, **input_options(args))
            result = analyse_memory(recordings, parallel=True, **options)
    from forcestate.memory.hysteresis import offer_hysteresis_model

    offer = offer_hysteresis_model(result, recordings, mass=options["mass"])
    if args.json:
        from forcestate.version import __version__

        extra = {} if offer is None else {"hysteresis_model": offer.to_dict()}
        write_json(args.json, {"forcestate_version": __version__, **result.to_dict(), **extra})
    if args.report:
        atomic_write_text(args.report, memory_report_html(result))
    if not args.quiet:
        print(result.summary())
        if offer is not None:
            print(offer.summary())
    return 0


def build_parser() -> argparse.ArgumentParser:
    from forcestate.io.options import add_input_options

    parser = _Parser(
        prog="forcestate", description="Identify nonlinear joints by force-state mapping."
    )
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)

    sim = sub.add_parser("simulate", help="simulate a joint under a modulated sine")
    sim.add_argument("--model", help="identified model JSON (from identify --json)")
    sim.add_argument("--input", help="force file (.csv/.npz: time, force[, displacement])")
    sim.add_argument(
        "--initial",
        help="with --model: rest (default), measured (first 50 displacement samples) or X0,V0",
    )
    sim.add_argument("--mass", type=MASS, help="mass M [kg]")
    sim.add_argument(
        "--term",
        action="append",
        metavar="NAME=VALUE",
        help="a term coefficient or shape parameter (repeat)",
    )
    sim.add_argument("--frequency", type=POSITIVE, help="carrier frequency [Hz]")
    sim.add_argument("--amplitude", type=POSITIVE, help="peak force [N]")
    sim.add_argument(
        "--cycles",
        type=POSITIVE,
        default=60,
        help="carrier cycles (default 60; the cycles x fs / f samples must fit in half the memory)",
    )
    sim.add_argument("--sample-rate", type=POSITIVE, help="fs [Hz] (default 100 x frequency)")
    sim.add_argument(
        "--sweep-start",
        type=POSITIVE,
        help="linear sweep from this frequency [Hz] up to --frequency instead",
    )
    sim.add_argument(
        "--noise",
        type=NON_NEGATIVE,
        default=0.0,
        help="white noise on every channel, fraction of its RMS",
    )
    sim.add_argument(
        "--bias",
        type=FINITE,
        default=0.0,
        help="accelerometer bias, fraction of the acceleration RMS",
    )
    sim.add_argument(
        "--resolution",
        type=FRACTION_OPEN,
        default=None,
        help="quantisation step, fraction of full scale (e.g. 2.5e-5)",
    )
    sim.add_argument("--velocity", action="store_true", help="also record a velocity channel")
    sim.add_argument(
        "--friction-velocity",
        type=POSITIVE,
        default=1e-5,
        help="regularisation velocity of sign(x') [m/s] (default 1e-5)",
    )
    sim.add_argument("--seed", type=SEED, default=0, help="noise seed (default 0)")
    sim.add_argument("--out", required=True, help="output .csv or .npz")
    sim.add_argument("--quiet", action="store_true")
    sim.set_defaults(func=cmd_simulate)

    ide = sub.add_parser("identify", help="identify a joint from a recording")
    ide.add_argument(
        "data",
        nargs="+",
        help="recording (.csv, .npz, .h5, .mat, .uff, .tdms, .zarr); several records of the "
        "same joint give one model fitted jointly (memory terms only then with --terms auto)",
    )
    ide.add_argument("--mass", type=MASS, help="mass M [kg] (required unless --fit-mass)")
    ide.add_argument(
        "--fit-mass", action="store_true", help="identify the mass M with the coefficients"
    )
    ide.add_argument(
        "--terms",
        required=True,
        help="comma-separated term names, e.g. k1,b1,k3, or 'auto' to select them",
    )
    ide.add_argument(
        "--shape",
        action="append",
        metavar="NAME=VALUE",
        help="fixed shape parameter, e.g. x_db=0.001",
    )
    ide.add_argument(
        "--estimator",
        choices=("smoother", "observer", "none", "spectral"),
        help="state estimator: smoother (Kalman + RTS, any channels; default), "
        "observer (the paper's filter, needs acceleration and displacement), "
        "none (all states measured), spectral (FFT derivatives of the displacement; the "
        "default with --objective displacement on a displacement-only band-limited record)",
    )
    ide.add_argument(
        "--objective",
        choices=("equation", "displacement"),
        default="equation",
        help="fit objective: equation (force residual, default) or displacement "
        "(compliance-weighted, approximates the free-run displacement error)",
    )
    ide.add_argument(
        "--observer-gains",
        metavar="K1,K2[,K3]",
        help="explicit continuous observer gains (three with the bias state, two without); "
        "default: the paper's rule (error dynamics at 3x the test frequency, 5 %% in 20 steps)",
    )
    add_fit_options(ide)
    ide.add_argument("--sample-rate", type=POSITIVE, help="fs [Hz] when the file has no time")
    add_input_options(ide)
    ide.add_argument(
        "--refine",
        choices=("simulation",),
        help="then minimise the free-run displacement error (reports both fits)",
    )
    ide.add_argument("--json", help="write the result as JSON")
    ide.add_argument("--map-csv", help="write the force-state map as CSV")
    ide.add_argument("--report", metavar="OUT.html", help="write a self-contained HTML report")
    ide.add_argument("--plots", metavar="DIR", help="write every figure as PNG into DIR")
    ide.add_argument(
        "--plot-format",
        choices=("png", "svg", "pdf"),
        default="png",
        help="also write the figures in this format (default png only)",
    )
    ide.add_argument(
        "--chunk-size",
        type=CHUNK,
        metavar="N",
        help="identify with the streaming engine, N samples a chunk (.h5/.hdf5/.zarr in the "
        "streaming layout are read chunk by chunk, other formats whole); records over 1 GiB "
        "are streamed automatically when the options allow",
    )
    ide.add_argument(
        "--dask",
        nargs="?",
        const="",
        metavar="SCHEDULER_ADDRESS",
        help="run the chunks on Dask (a local 2-worker cluster without an address)",
    )
    ide.add_argument("--quiet", action="store_true")
    ide.set_defaults(func=cmd_identify)

    rec = sub.add_parser("reconstruct", help="apply an identified model to another record")
    rec.add_argument("model", help="model JSON written by 'identify --json'")
    rec.add_argument("data", help="recording (.csv, .npz, .h5, .mat, .uff, .tdms)")
    rec.add_argument("--estimator", help="state estimator (default: the model's)")
    rec.add_argument("--sample-rate", type=POSITIVE, help="fs [Hz] when the file has no time")
    add_input_options(rec)
    rec.add_argument("--json", help="write the errors and provenance as JSON")
    rec.add_argument("--out", help="write the time series as CSV")
    rec.add_argument("--quiet", action="store_true")
    rec.set_defaults(func=cmd_reconstruct)

    mem = sub.add_parser(
        "memory", help="frequency/amplitude analysis of several tests: is there true memory?"
    )
    mem.add_argument("data", nargs="+", help="one recording per test")
    mem.add_argument("--mass", type=MASS, help="mass M [kg]")
    mem.add_argument("--fit-mass", action="store_true", help="fit the mass from the data")
    mem.add_argument("--estimator", help="state estimator (default: observer, else smoother)")
    mem.add_argument(
        "--significance",
        type=PROBABILITY,
        default=0.01,
        help="level of the chi-square tests (0.01)",
    )
    mem.add_argument("--sample-rate", type=POSITIVE, help="fs [Hz] when the files have no time")
    add_input_options(mem)
    mem.add_argument("--json", help="write the analysis as JSON")
    mem.add_argument("--report", help="write an HTML report with k_eff, b_eff vs f and amplitude")
    mem.add_argument(
        "--dask",
        nargs="?",
        const="",
        metavar="SCHEDULER_ADDRESS",
        help="read each record and estimate its states in a Dask task (a local 2-worker "
        "cluster without an address)",
    )
    mem.add_argument("--quiet", action="store_true")
    mem.set_defaults(func=cmd_memory)

    add_batch_parser(sub)

    plan = sub.add_parser("plan", help="recommend a modulated-sine test for a joint")
    plan.add_argument("--mass", type=PLAN_MASS, required=True, help="mass M [kg]")
    plan.add_argument(
        "--stiffness", type=PLAN_STIFFNESS, required=True, help="approximate stiffness k [N/m]"
    )
    plan.add_argument(
        "--max-displacement",
        type=PLAN_DISPLACEMENT,
        default=1e-3,
        help="wanted peak displacement [m] (default 0.001)",
    )
    plan.add_argument("--json", help="write the plan as JSON")
    plan.add_argument("--quiet", action="store_true")
    plan.set_defaults(func=cmd_plan)

    demo = sub.add_parser("demo", help="reproduce the paper's simulation study")
    demo.add_argument("--out", default="demo-output", help="output folder")
    demo.add_argument("--seed", type=SEED, default=1, help="seed of the noisy check")
    demo.add_argument("--quiet", action="store_true")
    demo.set_defaults(func=cmd_demo)
    return parser


def _run(args) -> int:
    """The command inside one output transaction, SIGTERM raising like SIGINT."""
    from forcestate.cli_checks import extension_warnings, interruptible, output_transaction, warn

    with interruptible():
        transaction = output_transaction(args)
        warn(extension_warnings(args))
        with transaction:
            return args.func(args)


def main(argv=None) -> int:
    """Entry point of ``forcestate``; returns the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if args.version:
            from forcestate.version import __version__

            print(f"forcestate {__version__}")
            return 0
        if args.command is None:
            parser.print_help()
            raise InputError("give a command (forcestate COMMAND --help for its options)")
        return _run(args)
    except InputError as exc:
        print(f"forcestate: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("forcestate: interrupted (SIGINT); no output written", file=sys.stderr)
        return 130
    except Terminated:
        print("forcestate: terminated (SIGTERM); no output written", file=sys.stderr)
        return 143
    except BrokenPipeError:
        # the reader of our output went away (e.g. `| head`): stop quietly
        sys.stdout = open(os.devnull, "w")
        return 0
    except OSError as exc:
        name = f" '{exc.filename}'" if exc.filename else ""
        print(f"forcestate: error:{name} {exc.strerror or exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
