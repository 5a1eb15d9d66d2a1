"""``forcestate identify``: its parser and command, for one record or several jointly.

Parse, call, write, as :mod:`forcestate.cli`; the streamed run is in :mod:`forcestate.cli_stream`.
"""

from __future__ import annotations

from forcestate import cli_stream
from forcestate.cli_checks import (
    CHUNK,
    MASS,
    POSITIVE,
    duplicate_warnings,
    say,
    shape_values,
    warn,
)
from forcestate.cli_stream import (
    add_fit_options,
    identify_chunked,
    observer_options,
    streams_automatically,
    streams_loaded,
)
from forcestate.errors import InputError


def _refuse_for_records(args) -> None:
    """The options a joint fit of several records does not take, refused in one line."""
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


def _write_records_report(args, result) -> None:
    """The HTML report of a joint fit: the joint model, then every record's sections."""
    from forcestate.plots import identification_figures
    from forcestate.report import Section, identification_sections, write_report

    sections = [Section("Joint model and term selection", text=result.summary())]
    figures = {}
    for k, (path, record) in enumerate(zip(args.data, result.records, strict=True)):
        sections += identification_sections(record, prefix=f"record {k + 1} ({path}): ")
        for stem, (caption, figure) in identification_figures(record).items():
            figures[f"record{k + 1}_{stem}"] = (f"record {k + 1}: {caption}", figure)
    write_report(
        args.report,
        title="Force-state identification report (joint fit of several records)",
        extra_sections=sections,
        figures=figures,
        surfaces={f"record {k + 1}": r.force_map for k, r in enumerate(result.records)},
    )


def _write_records_outputs(args, result) -> None:
    """--json, --plots and --report of a joint fit of several records."""
    from forcestate.io import write_json
    from forcestate.io.provenance import file_record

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
        save_figures(figures, args.plots, ("png", args.plot_format or "png"))
    if args.report:
        _write_records_report(args, result)


def _identify_records(args) -> int:
    """``identify A B C``: one model fitted jointly over the records."""
    from forcestate.io import read_recording
    from forcestate.io.options import input_options
    from forcestate.multirecord import identify_joint

    _refuse_for_records(args)
    recordings = [read_recording(path, **input_options(args)) for path in args.data]
    warn(duplicate_warnings(args.data, "identify"))  # once every record has been read
    terms = args.terms.strip()
    result = identify_joint(  # with the joint model's negative-coefficient warnings
        recordings,
        mass=args.mass,
        fit_mass=args.fit_mass,
        terms=terms if terms == "auto" else [t.strip() for t in terms.split(",") if t.strip()],
        shape=shape_values(args),
        estimator=args.estimator or "smoother",
        sign_velocity_fraction=args.sign_velocity_fraction,
        map_bins=(args.bins, args.bins),
    )
    _write_records_outputs(args, result)
    if not args.quiet:
        say(result.summary())
    return 0


MAP_CSV_COLUMNS = (
    "displacement",
    "velocity",
    "count",
    "mean_transmitted_force",
    "std_transmitted_force",
    "hole",
)


def _refined(args, result, recording):
    """The --refine simulation fit from the equation-error result, or None without it."""
    if args.refine != "simulation":
        return None
    from forcestate.refine import refine_simulation

    if recording.displacement is None:
        raise InputError("--refine simulation needs a displacement channel")
    return refine_simulation(
        result.model, recording.force, recording.displacement, recording.sample_rate
    )


def _write_outputs(args, result, refinement) -> None:
    """--json, --map-csv, --plots and --report of one record's identification."""
    from forcestate.io import write_csv_rows, write_json
    from forcestate.io.options import input_files

    if args.json:
        extra = {} if refinement is None else {"refinement": refinement.to_dict()}
        if refinement is not None:
            extra.update(refinement.model.to_dict())
        write_json(args.json, {**result.to_dict(), **extra, "inputs": input_files(args)})
    if args.map_csv:
        write_csv_rows(args.map_csv, list(MAP_CSV_COLUMNS), result.force_map.to_rows())
    if args.plots:
        from forcestate.plots import identification_figures, save_figures

        save_figures(identification_figures(result), args.plots, ("png", args.plot_format or "png"))
    if args.report:
        from forcestate.report import Section, write_report

        extra = (
            []
            if result.selection is None
            else [Section("Term selection", text=result.selection.summary())]
        )
        if refinement is not None:  # the JSON's top-level parameters are the refined ones
            note = (
                "The JSON's top-level parameters are the simulation-error values when the "
                "refinement is kept; the tables and figures above show the equation-error fit."
            )
            text = f"{refinement.summary()}\n\n{note}"
            extra.append(Section("Refinement by simulation error (--refine simulation)", text=text))
        write_report(args.report, identification=result, extra_sections=extra)


def _identify_in_memory(args, recording):
    """:func:`forcestate.pipeline.identify` with the command's options."""
    from forcestate.pipeline import identify

    return identify(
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


def _over_threshold(recording) -> bool:
    """The record's channels exceed the streaming threshold: only then is
    :func:`~forcestate.cli_stream.streams_loaded` asked (its check of the options
    imports the streaming engine, 0.3 s that an in-memory run does not need)."""
    roles = (recording.force, recording.acceleration, recording.displacement)
    size = sum(values.nbytes for values in roles if values is not None)
    return size > cli_stream.STREAM_THRESHOLD_BYTES  # read at the call: one threshold


def cmd_identify(args) -> int:
    """``identify``: several records jointly, streamed (asked for or by size), or in memory."""
    from forcestate.io import read_recording
    from forcestate.io.options import input_options

    if args.plot_format is not None and not args.plots:
        raise InputError("--plot-format names the figures' format; give --plots DIR too")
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
    if args.mass is not None and args.fit_mass:  # the API's own words name its arguments
        raise InputError("give either --mass KG or --fit-mass, not both")
    if args.terms.strip() == "auto" and args.fit_on == "map":
        raise InputError("--terms auto selects on the samples; drop --fit-on map")
    if not in_memory and _over_threshold(recording) and streams_loaded(args, recording):
        return identify_chunked(args, automatic=True, recording=recording)
    result = _identify_in_memory(args, recording)
    refinement = _refined(args, result, recording)
    _write_outputs(args, result, refinement)
    if not args.quiet:
        say(result.summary())
        if refinement is not None:
            say("\n" + refinement.summary())
    return 0


def _add_model_options(ide) -> None:
    """The record and the model: terms, mass, shape values, estimator, objective."""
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
        "(compliance-weighted, approximates the free-run displacement error; with "
        "--terms auto the terms are judged on the weighted rows and the set's size by a "
        "free run on the record's last 20 %%)",
    )
    ide.add_argument(
        "--observer-gains",
        metavar="K1,K2[,...]",
        help="explicit continuous observer gains: on a displacement record K1,K2,K3 (> 0, "
        "the error polynomial s^3 + K1 s^2 + K2 s + K3, with the bias state) or K1,K2 (without "
        "it); on a displacement+velocity record 6 values (4 without the bias state), the "
        "gains of rows x, x', bias by columns displacement, velocity, read row by row (as the "
        "JSON estimation.gains); default: the paper's rule (error dynamics at 3x the test "
        "frequency, 5 %% in 20 steps; with a velocity channel each channel corrects its own "
        "state at the same poles)",
    )


def _add_output_options(ide) -> None:
    """What is written: JSON, map CSV, report, figures."""
    ide.add_argument("--json", help="write the result as JSON")
    ide.add_argument("--map-csv", help="write the force-state map as CSV")
    ide.add_argument("--report", metavar="OUT.html", help="write a self-contained HTML report")
    ide.add_argument("--plots", metavar="DIR", help="write every figure as PNG into DIR")
    ide.add_argument(
        "--plot-format",
        choices=("png", "svg", "pdf"),
        default=None,
        help="with --plots: also write the figures in this format (default png only)",
    )


def _add_engine_options(ide) -> None:
    """How the record is run: streamed in chunks, or on Dask."""
    ide.add_argument(
        "--chunk-size",
        type=CHUNK,
        metavar="N",
        help="identify with the streaming engine, N samples a chunk (.h5/.hdf5/.zarr in the "
        "streaming layout, or mapped by --channel/--channel-map with the sample rate an "
        "attribute or given, are read chunk by chunk, other formats whole); records over "
        "1 GiB are streamed automatically when the options allow",
    )
    ide.add_argument(
        "--dask",
        nargs="?",
        const="",
        metavar="SCHEDULER_ADDRESS",
        help="run the observer's chunks on Dask (a local 2-worker cluster without an "
        "address); the smoother's passes run in order on this machine, without Dask",
    )


def add_identify_parser(sub) -> None:
    """The ``identify`` command and its options."""
    from forcestate.io.options import add_input_options

    ide = sub.add_parser("identify", help="identify a joint from a recording")
    _add_model_options(ide)
    add_fit_options(ide)
    ide.add_argument("--sample-rate", type=POSITIVE, help="fs [Hz] when the file has no time")
    add_input_options(ide)
    ide.add_argument(
        "--refine",
        choices=("simulation",),
        help="then minimise the free-run displacement error (reports both fits)",
    )
    _add_output_options(ide)
    _add_engine_options(ide)
    ide.add_argument("--quiet", action="store_true")
    ide.set_defaults(func=cmd_identify)
