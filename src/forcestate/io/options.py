"""Command-line options for reading data, shared by every subcommand that reads a record."""

from __future__ import annotations

from forcestate.io.provenance import file_record


def add_input_options(parser) -> None:
    """Add ``--channel-map``, ``--channel``, ``--format`` and ``--lenient`` to a parser."""
    parser.add_argument(
        "--channel-map", metavar="FILE.toml", help="channel map of the rig (roles, units, ...)"
    )
    parser.add_argument(
        "--channel",
        action="append",
        metavar="ROLE=NAME[:UNIT][,KEY=VALUE]",
        help="map a channel, e.g. 'acceleration=Accel Z:g' or "
        "'force=Load:mV,sensitivity=2.25 mV/N,sign=-1' (repeat; overrides the map)",
    )
    parser.add_argument(
        "--format", choices=("csv", "npz", "hdf5", "mat", "uff", "tdms"), help="override extension"
    )
    parser.add_argument(
        "--lenient",
        action="store_true",
        help="magnitudes that suggest a wrong unit are warnings, not errors",
    )


def input_options(args) -> dict:
    """Keyword arguments of :func:`forcestate.io.read_recording` from parsed options."""
    options = {"channels": tuple(args.channel or ()), "strict": not args.lenient}
    if getattr(args, "sample_rate", None) is not None:
        options["sample_rate"] = args.sample_rate
    if args.channel_map:
        options["channel_map"] = args.channel_map
    if args.format:
        options["format"] = args.format
    return options


def input_files(args, *extra) -> list:
    """SHA-256 records of the data file, the channel map and any ``extra`` (role, path)."""
    records = [file_record(args.data, "data")]
    if args.channel_map:
        records.append(file_record(args.channel_map, "channel_map"))
    records += [file_record(path, role) for role, path in extra]
    return records
