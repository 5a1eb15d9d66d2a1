"""``forcestate simulate``: its parser and command (parse, call, write; no numerics)."""

from __future__ import annotations

from pathlib import Path

from forcestate.cli_checks import (
    FINITE,
    FRACTION_OPEN,
    MASS,
    NON_NEGATIVE,
    POSITIVE,
    SEED,
    key_values,
    say,
)
from forcestate.errors import InputError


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
    import numpy as np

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
        say(f"simulated {force.size} samples at {rate:g} Hz; wrote {args.out}")
    return 0


def _simulated_parameters(args) -> dict:
    """The checked --term NAME=VALUE coefficients and shape values of ``simulate``."""
    from forcestate.model import check_shape_value
    from forcestate.terms import SHAPE_PARAMETERS, split_parameters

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
    return parameters


def cmd_simulate(args) -> int:
    """``simulate``: a model under a force file, or a joint under a sine or sweep, measured."""
    import numpy as np

    from forcestate.cli_checks import check_simulated_samples
    from forcestate.excitation import modulated_sine, sine_sweep
    from forcestate.simulate import measure, simulate

    if args.model:
        return _simulate_model(args)
    parameters = _simulated_parameters(args)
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
        say(f"wrote {recording.n_samples} samples at {rate:g} Hz to {args.out}")
    return 0


def _add_joint_options(sim) -> None:
    """The joint: a model JSON with its force file, or a mass and terms."""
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


def _add_excitation_options(sim) -> None:
    """The excitation: modulated sine or sweep."""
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


def _add_sensor_options(sim) -> None:
    """The sensor model: noise, bias, resolution, channels, friction regularisation."""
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


def add_simulate_parser(sub) -> None:
    """The ``simulate`` command: a joint under a modulated sine or sweep, or a model."""
    sim = sub.add_parser("simulate", help="simulate a joint under a modulated sine")
    _add_joint_options(sim)
    _add_excitation_options(sim)
    _add_sensor_options(sim)
    sim.add_argument("--seed", type=SEED, default=0, help="noise seed (default 0)")
    sim.add_argument("--out", required=True, help="output .csv or .npz")
    sim.add_argument("--quiet", action="store_true")
    sim.set_defaults(func=cmd_simulate)
