"""The streaming and Dask commands of the CLI: ``identify --chunk-size/--dask`` and ``batch``.

Parsing and writing only, as :mod:`forcestate.cli`; the engines are in
:mod:`forcestate.stream`.
"""

from __future__ import annotations

import math
from pathlib import Path

from forcestate.cli_checks import (
    BINS,
    CHUNK,
    FRACTION,
    MASS,
    POSITIVE,
    batch_terms,
    key_values,
    say,
    shape_values,
    warn,
)
from forcestate.errors import InputError

STREAM_THRESHOLD_BYTES = 1 << 30  # larger records are streamed automatically
ZARR_ONLY_STREAMED = "a Zarr record is read by the streaming engine only, which does not do {}"


def unstreamed_option(args) -> str | None:
    """The first identify option the streaming engine lacks, as a phrase; None if none."""
    from forcestate.stream import TERM_CODES
    from forcestate.terms import shape_names

    if args.estimator == "none":
        return "--estimator none"
    if args.refine:
        return "--refine"
    terms = [t.strip() for t in args.terms.split(",") if t.strip()]  # as terms.parse_terms
    if terms == ["auto"]:  # streamed selection: forcestate.stream.autoselect
        return _unstreamed_selection(args)
    unknown = [t for t in terms if t not in TERM_CODES]
    if unknown:
        return f"--terms {','.join(unknown)} (streamed terms: {', '.join(TERM_CODES)})"
    given = key_values(args.shape, "--shape")
    free = [name for name in shape_names(terms) if name not in given]
    if free:
        return f"a fitted shape parameter ({', '.join(free)}; give it with --shape NAME=VALUE)"
    return None


def _unstreamed_selection(args) -> str | None:
    """What the streamed ``--terms auto`` lacks among the options, as a phrase; None if none:
    it runs on samples, in order (not on Dask), with every candidate's shape given."""
    from forcestate.stream.autoselect import free_shape_names, library_of

    if getattr(args, "dask", None) is not None:
        return "--terms auto on Dask (the selection reads the chunks in order; drop --dask)"
    if args.fit_on != "samples":
        return "--terms auto with --fit-on map (the selection fits on samples)"
    free = free_shape_names(library_of(), key_values(args.shape, "--shape"))
    if free:
        values = " ".join(f"--shape {name}=VALUE" for name in free)
        return f"--terms auto with a searched shape parameter ({', '.join(free)}; give {values})"
    return None


def refuse_unstreamed(args) -> None:
    """One-line refusal of ``--chunk-size``/``--dask`` with an option streaming lacks."""
    missing = unstreamed_option(args)
    if missing is not None and Path(args.data).suffix.lower() == ".zarr":
        raise InputError(ZARR_ONLY_STREAMED.format(missing), source=str(args.data))
    if missing is not None:
        raise InputError(
            f"--chunk-size and --dask run the streaming engine, which does not do {missing}; "
            "drop --chunk-size/--dask to identify in memory"
        )


def _streamable(args) -> bool:
    """The options ask for nothing the streaming engine lacks."""
    given = args.mass is not None or getattr(args, "fit_mass", False)
    return given and unstreamed_option(args) is None


def streams_automatically(args) -> bool:
    """A large .h5/.hdf5 record its --channel, --channel-map, --sample-rate or --lenient
    (none: the datasets named after the roles) map without reading its values
    (:func:`forcestate.stream.mapped.streams_mapped`), with options streaming supports."""
    path = Path(args.data)
    if path.suffix.lower() == ".zarr":  # only the streaming engine reads Zarr
        if path.is_dir():
            refuse_unstreamed(args)  # the missing mass: stream_options says so
        return path.is_dir()
    if path.suffix.lower() not in (".h5", ".hdf5") or not path.is_file():
        return False
    if path.stat().st_size <= STREAM_THRESHOLD_BYTES or not _streamable(args):
        return False
    if args.format:
        return False
    from forcestate.stream.mapped import streams_mapped

    return streams_mapped(path, read_options_of(args) or {})


def streams_loaded(args, recording) -> bool:
    """A record read whole whose channels exceed the threshold, with streamable options:
    the in-memory pipeline would need several times its size, the streamed one little."""
    roles = (recording.force, recording.acceleration, recording.displacement)
    if any(values is None for values in roles) or not _streamable(args):
        return False
    return sum(values.nbytes for values in roles) > STREAM_THRESHOLD_BYTES


def read_options_of(args) -> dict | None:
    """read_recording options given on the command line, None when there are none
    (then an HDF5/Zarr record in the streaming layout is read chunk by chunk)."""
    from forcestate.io.options import input_options

    read = input_options(args)
    special = set(read) - {"channels", "strict"} or read["channels"] or not read["strict"]
    return read if special else None


def check_stream_record(path) -> None:
    """Refuse, with one line, a path that is not a record file (a Zarr record is a
    folder), before any record of a batch is identified; what it holds is checked when it
    is opened, as a record read whole is (:func:`forcestate.stream.mapped.record_source`)."""
    from forcestate.io.files import check_input_file

    path = Path(path)
    if path.suffix.lower() != ".zarr":
        check_input_file(path, what="recording")
    elif not path.is_dir():
        raise InputError("Zarr record not found", source=str(path))


def stream_options(args) -> dict:
    """Keyword arguments of the streaming engines from ``identify``/``batch`` options."""
    from forcestate.stream import DEFAULT_CHUNK_SIZE

    fit_mass = bool(getattr(args, "fit_mass", False))  # batch has no --fit-mass
    if fit_mass and args.mass is not None:
        raise InputError("give either --mass KG or --fit-mass, not both")
    if args.mass is None and not fit_mass:
        raise InputError("give --mass KG, or --fit-mass to identify the mass")
    from forcestate.cli_checks import BYTES_PER_SIMULATED_SAMPLE, memory_bytes

    limit = memory_bytes() // 2 // BYTES_PER_SIMULATED_SAMPLE
    if args.chunk_size is not None and args.chunk_size > limit:
        raise InputError(
            f"--chunk-size {args.chunk_size}: at most {limit} samples a chunk fit in this "
            "machine's memory"
        )
    return {
        "mass": args.mass,
        "fit_mass": fit_mass,
        "terms": args.terms,
        "shape": shape_values(args),
        "fit_on": args.fit_on,
        "map_bins": (args.bins, args.bins),
        "sign_velocity_fraction": args.sign_velocity_fraction,
        "chunk_size": args.chunk_size or DEFAULT_CHUNK_SIZE,
        "estimator": args.estimator,
        **observer_options(args),
    }


SMOOTHER_ON_DASK = (
    "--dask: the smoother's forward and backward passes run over the chunks in order, "
    "on this machine; no Dask cluster is used (--estimator observer runs its chunks on Dask)"
)


def identify_chunked(args, automatic: bool = False, recording=None) -> int:
    """``identify --chunk-size N`` / ``--dask [ADDRESS]``: the streaming or Dask engine.

    HDF5/Zarr records in the streaming layout, and HDF5 records their channel options
    map unread (:mod:`forcestate.stream.mapped`), are read chunk by chunk, any other
    record whole (``recording``, when it has been read already).
    """
    from dataclasses import replace

    from forcestate.io import write_csv_rows, write_json
    from forcestate.stream import ArraySource, identify_stream
    from forcestate.stream.mapped import record_source

    refuse_unstreamed(args)
    options = stream_options(args)
    if recording is None:
        check_stream_record(args.data)
        source = record_source(args.data, read_options_of(args))
    else:
        arrays = (recording.force, recording.acceleration, recording.displacement)
        source = ArraySource.of_recording(recording, str(args.data))
    note = None
    if automatic:
        how = (
            f"identified chunk by chunk with the {args.estimator} "
            f"({options['chunk_size']} samples a chunk; --chunk-size sets it)"
        )
        if Path(args.data).suffix.lower() == ".zarr":
            note = f"streaming: {args.data} is a Zarr record, {how}"
        else:
            loaded = recording is not None
            size = sum(a.nbytes for a in arrays) if loaded else Path(args.data).stat().st_size
            what = "holds channels of" if loaded else "is"
            limit = STREAM_THRESHOLD_BYTES / 2**30
            note = f"streaming: {args.data} {what} {size / 2**30:.2f} GiB (over {limit:.3g} GiB), "
            note += how
        if not args.quiet:
            say(note, now=True)
    try:
        if args.dask is None or args.estimator == "smoother":
            if args.dask is not None:
                if args.dask:  # an address that is not one is refused all the same
                    from forcestate.stream.distributed import check_address

                    check_address(args.dask)
                warn([SMOOTHER_ON_DASK])
            result = identify_stream(source, **options)
        else:
            from forcestate.stream.distributed import connect, identify_dask

            with connect(args.dask or None):
                result = identify_dask(source, **options)
        if note:
            result = replace(result, options={**result.options, "streaming": note})
        if args.json:  # the document of the in-memory run, as cli_identify writes it
            write_json(args.json, {**result.to_dict(), "inputs": stream_inputs(args)})
        if args.map_csv:
            header = ["displacement", "velocity", "count", "mean_transmitted_force"]
            header += ["std_transmitted_force", "hole"]
            write_csv_rows(args.map_csv, header, result.force_map.to_rows())
        if args.plots or args.report:
            start = float(source.start_time)  # the time base's (a time column's first)
            write_stream_figures(args, source, result, options, start_time=start)
    finally:
        source.close()
    if not args.quiet:
        say(result.summary())
    return 0


def write_stream_figures(args, source, result, options: dict, *, start_time: float = 0.0):
    """``--plots DIR`` and ``--report R.html`` of a streamed run: one more pass over the
    record (:func:`forcestate.stream.display.display_sample`, also after ``--dask``: run
    here, chunk by chunk in order, on the same source) gives the figures' states; the
    report's tables and warnings are the streamed result's.  Written atomically as the
    in-memory run writes them (:func:`forcestate.plots.save_figures`,
    :func:`forcestate.report.write_report`)."""
    from forcestate.stream.display import display_plan, display_sample, displayed

    plan = display_plan(source, result, options)
    display = displayed(result, display_sample(source, plan, result), start_time=start_time)
    if args.plots:
        from forcestate.plots import identification_figures, save_figures

        save_figures(
            identification_figures(display), args.plots, ("png", args.plot_format or "png")
        )
    if args.report:
        from forcestate.report import Section, write_report

        extra = (
            []
            if result.selection is None
            else [Section("Term selection", text=result.selection.summary())]
        )
        write_report(args.report, identification=result, extra_sections=extra, display=display)


def stream_inputs(args) -> list:
    """The JSON ``inputs`` of a streamed run: the in-memory run's file records
    (:func:`forcestate.io.options.input_files`); a Zarr record, a folder, has no digest."""
    from forcestate.io.options import input_files
    from forcestate.io.provenance import file_record

    path = Path(args.data)
    if not path.is_dir():
        return input_files(args)
    records = [{"path": str(path), "sha256": None, "bytes": None, "role": "data"}]
    if args.channel_map:
        records.append(file_record(args.channel_map, "channel_map"))
    return records


def observer_options(args) -> dict:
    """Explicit observer gains from ``--observer-gains``: K1,K2[,K3] for a displacement
    channel, 4 or 6 values (row by row) for displacement and velocity
    (:func:`forcestate.estimation.observer.observer_gains` checks them against the record)."""
    if args.observer_gains is None:
        return {}
    if args.estimator != "observer":
        raise InputError("--observer-gains needs --estimator observer")
    try:
        gains = [float(value) for value in args.observer_gains.split(",")]
    except ValueError:
        raise InputError(
            f"--observer-gains '{args.observer_gains}' is not a list of numbers"
        ) from None
    positive = len(gains) > 3 or all(g > 0 for g in gains)  # with velocity: any sign
    if len(gains) not in (2, 3, 4, 6) or not all(math.isfinite(g) for g in gains) or not positive:
        raise InputError(
            f"--observer-gains '{args.observer_gains}' must be 3 finite gains > 0 (2 without "
            "the bias state) for a displacement channel, or 6 finite gains (4 without it) "
            "for displacement+velocity"
        )
    return {"gains": gains, "augmented": len(gains) in (3, 6)}


def cmd_batch(args) -> int:
    """``batch``: identify every record (one Dask task each) and pool them."""
    from forcestate.cli_checks import duplicate_warnings
    from forcestate.io import write_json
    from forcestate.stream.distributed import connect, identify_batch

    if args.estimator == "none":
        raise InputError("batch runs the smoother or the observer")
    warn(duplicate_warnings(args.data, "batch"))
    read_options = read_options_of(args)
    for path in args.data:
        check_stream_record(path)
    options = stream_options(args)
    if args.dask is None:
        result = identify_batch(args.data, read_options=read_options, **options)
    else:
        with connect(args.dask or None):
            result = identify_batch(args.data, read_options=read_options, **options)
    if args.json:
        from forcestate.version import __version__

        write_json(args.json, {"forcestate_version": __version__, **result.to_dict()})
    if not args.quiet:
        say(result.summary())
    return 0


def add_fit_options(parser) -> None:
    """The fit and map options that ``identify`` and ``batch`` share."""
    parser.add_argument("--fit-on", choices=("samples", "map"), default="samples")
    parser.add_argument("--bins", type=BINS, default=25, help="map cells per axis (default 25)")
    parser.add_argument(
        "--sign-velocity-fraction",
        type=FRACTION,
        default=0.05,
        help="friction fits skip |v| below this fraction of max |v| (0.05)",
    )


def add_batch_parser(sub) -> None:
    """The ``batch`` subcommand."""
    from forcestate.io.options import add_input_options

    bat = sub.add_parser(
        "batch",
        help="identify many records (one Dask task each) and pool their sufficient statistics",
    )
    bat.add_argument(
        "data",
        nargs="+",
        help="recordings: .h5/.hdf5/.zarr in the streaming layout, or mapped by "
        "--channel/--channel-map with the sample rate an attribute or given, are read chunk "
        "by chunk, other formats whole in their task",
    )
    bat.add_argument("--mass", type=MASS, required=True, help="mass M [kg]")
    bat.add_argument("--terms", required=True, type=batch_terms, help="e.g. k1,b1,k3")
    bat.add_argument("--shape", action="append", metavar="NAME=VALUE", help="fixed shape parameter")
    bat.add_argument("--estimator", default="smoother", choices=("smoother", "observer"))
    bat.add_argument(
        "--observer-gains",
        metavar="K1,K2[,...]",
        help="explicit observer gains, as identify's (6 or 4 values on records with a "
        "velocity channel)",
    )
    add_fit_options(bat)
    bat.add_argument("--chunk-size", type=CHUNK, metavar="N", help="samples a chunk")
    bat.add_argument("--sample-rate", type=POSITIVE, help="fs [Hz] when the files have no time")
    add_input_options(bat)
    bat.add_argument(
        "--dask",
        nargs="?",
        const="",
        metavar="SCHEDULER_ADDRESS",
        help="run the records on a Dask cluster (a local 2-worker cluster without an "
        "address; without --dask, Dask's threads in this process)",
    )
    bat.add_argument("--json", help="write the per-record and pooled results as JSON")
    bat.add_argument("--quiet", action="store_true")
    bat.set_defaults(func=cmd_batch)
