"""The ``forcestate`` command line: parse, call, write.  No numerics here.

Every user error is an :class:`~forcestate.errors.InputError`, printed as one
line on stderr with exit code 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from forcestate.cli_checks import (
    FRACTION,
    MASS,
    PLAN_DISPLACEMENT,
    PLAN_MASS,
    PLAN_STIFFNESS,
    POSITIVE,
    PROBABILITY,
    SEED,
    Terminated,
    say,
    silence_stdout,
)
from forcestate.cli_identify import add_identify_parser
from forcestate.cli_simulate import add_simulate_parser
from forcestate.cli_stream import add_batch_parser, observer_options
from forcestate.errors import InputError
from forcestate.threads import one_blas_thread_at_load


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors and exit code 2; ranged types show their range."""

    def error(self, message):
        raise InputError(f"{self.prog}: {message}")

    def add_argument(self, *names, **options):
        kind = options.get("type")
        if hasattr(kind, "describe") and options.get("help"):
            options["help"] = f"{options['help']}; allowed: {kind.describe()}"
        return super().add_argument(*names, **options)


def cmd_reconstruct(args) -> int:
    from forcestate.io import read_recording, write_csv_rows, write_json
    from forcestate.io.options import input_files, input_options
    from forcestate.model import load_model
    from forcestate.reconstruct import reconstruct, recorded_sign_velocity_fraction

    model, saved = load_model(args.model)
    fraction = recorded_sign_velocity_fraction(saved, source=args.model)  # identify's mask
    args.estimator = args.estimator or (saved.get("options") or {}).get("estimator") or "observer"
    gains = observer_options(args)  # --observer-gains: refused unless the observer runs
    recording = read_recording(args.data, **input_options(args))
    result = reconstruct(
        model,
        recording,
        estimator=args.estimator,
        estimator_options=gains,
        identified_ranges=saved.get("map"),
        sign_velocity_fraction=fraction,
    )
    if args.json:
        inputs = input_files(args, ("model", args.model))
        write_json(args.json, {**result.to_dict(), "inputs": inputs})
    if args.out:
        series = result.series()
        write_csv_rows(args.out, list(series), zip(*series.values(), strict=True))
    if not args.quiet:
        say(result.summary())
    return 0


def cmd_plan(args) -> int:
    from forcestate.io import write_json
    from forcestate.planning import plan_test

    plan = plan_test(args.mass, args.stiffness, args.max_displacement)
    if args.json:
        write_json(args.json, plan.to_dict())
    if not args.quiet:
        say(plan.summary())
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
        say(text)
        say(f"results written to {out}/ (report: {out / 'report.html'})")
    return 0


def cmd_memory(args) -> int:
    from forcestate.cli_checks import duplicate_warnings, warn
    from forcestate.io import atomic_write_text, read_recording, write_json
    from forcestate.io.options import input_options
    from forcestate.memory import analyse_memory, memory_report_html

    if (args.mass is None) == (not args.fit_mass):
        raise InputError("give exactly one of --mass KG and --fit-mass")
    if len(args.data) == 1:  # true whatever the answer; the analysis's warnings fit it
        warn(
            [
                "memory: a single record tests amplitude dependence only: neither frequency "
                "dependence (linear memory) nor a rate-independent loss (hysteresis) can be "
                "shown without tests at several frequencies"
            ]
        )
    warn(duplicate_warnings(args.data, "memory"))
    options = {
        "mass": None if args.fit_mass else args.mass,
        "estimator": args.estimator,
        "significance": args.significance,
        "margin": args.margin,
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
        say(result.summary())
        if offer is not None:
            say(offer.summary())
    return 0


def _add_reconstruct_parser(sub) -> None:
    """The ``reconstruct`` command: apply an identified model to another record."""
    from forcestate.io.options import add_input_options

    rec = sub.add_parser("reconstruct", help="apply an identified model to another record")
    rec.add_argument("model", help="model JSON written by 'identify --json'")
    rec.add_argument("data", help="recording (.csv, .npz, .h5, .mat, .uff, .tdms)")
    rec.add_argument("--estimator", help="state estimator (default: the model's)")
    rec.add_argument(
        "--observer-gains",
        metavar="K1,K2[,...]",
        help="explicit continuous observer gains (as identify's: 3 or 2 values, 6 or 4 on a "
        "record with a velocity channel); default: designed for this record's test frequency",
    )
    rec.add_argument("--sample-rate", type=POSITIVE, help="fs [Hz] when the file has no time")
    add_input_options(rec)
    rec.add_argument(
        "--json",
        help="write the errors (on identify's sample mask, from the model's "
        "options.sign_velocity_fraction, and on all samples) and provenance as JSON",
    )
    rec.add_argument("--out", help="write the time series (with both sample masks) as CSV")
    rec.add_argument("--quiet", action="store_true")
    rec.set_defaults(func=cmd_reconstruct)


def _add_memory_parser(sub) -> None:
    """The ``memory`` command: frequency/amplitude analysis of several tests."""
    from forcestate.io.options import add_input_options

    mem = sub.add_parser(
        "memory", help="frequency/amplitude analysis of several tests: is there true memory?"
    )
    mem.add_argument("data", nargs="+", help="one recording per test")
    mem.add_argument("--mass", type=MASS, help="mass M [kg]")
    mem.add_argument("--fit-mass", action="store_true", help="fit the mass from the data")
    mem.add_argument(
        "--estimator", help="state estimator (default: smoother; observer: the paper's filter)"
    )
    mem.add_argument(
        "--significance",
        type=PROBABILITY,
        default=0.01,
        help="level of the chi-square tests (0.01)",
    )
    mem.add_argument(
        "--margin",
        type=FRACTION,
        default=0.01,
        metavar="FRACTION",
        help="equivalence margin: differences up to this fraction of the dynamic stiffness "
        "|k_eff + i omega b_eff| (of the RMS force for the amplitude test) count as none "
        "even when statistically significant (0.01; 0: the chi-square tests alone)",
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


def _add_plan_parser(sub) -> None:
    """The ``plan`` command: recommend a modulated-sine test."""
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


def _add_demo_parser(sub) -> None:
    """The ``demo`` command: reproduce the paper's simulation study."""
    demo = sub.add_parser("demo", help="reproduce the paper's simulation study")
    demo.add_argument("--out", default="demo-output", help="output folder")
    demo.add_argument("--seed", type=SEED, default=1, help="seed of the noisy check")
    demo.add_argument("--quiet", action="store_true")
    demo.set_defaults(func=cmd_demo)


def build_parser() -> argparse.ArgumentParser:
    """The ``forcestate`` parser: one adder a command."""
    parser = _Parser(
        prog="forcestate", description="Identify nonlinear joints by force-state mapping."
    )
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)
    add_simulate_parser(sub)
    add_identify_parser(sub)
    _add_reconstruct_parser(sub)
    _add_memory_parser(sub)
    add_batch_parser(sub)
    _add_plan_parser(sub)
    _add_demo_parser(sub)
    return parser


def _run(args) -> int:
    """The command inside one output transaction, SIGTERM raising like SIGINT; its
    summary printed once the transaction has committed (the outputs are on disk)."""
    from forcestate.cli_checks import (
        extension_warnings,
        input_digests,
        interruptible,
        output_transaction,
        summary_after_commit,
        warn,
    )
    from forcestate.pages import small_pages

    with interruptible():
        transaction = output_transaction(args)
        warn(extension_warnings(args))
        # record-sized arrays on small pages; the inputs' SHA-256 for --json hashed meanwhile
        with summary_after_commit(), transaction, small_pages(), input_digests(args):
            return args.func(args)


def main(argv=None) -> int:
    """Entry point of ``forcestate``; returns the exit code."""
    one_blas_thread_at_load()  # before build_parser imports numpy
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
        # the reader of standard output went away (e.g. `| head`) while `--json -` or
        # `--out -` was written at the commit, the files already renamed: stop quietly
        silence_stdout()
        return 0
    except OSError as exc:
        name = f" '{exc.filename}'" if exc.filename else ""
        print(f"forcestate: error:{name} {exc.strerror or exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
