"""What the CLI checks before any work: option ranges, output paths, signals, warnings.

Option types refuse a value outside its range where it is parsed (the range is in
``--help``); :func:`output_transaction` checks every output path of a command and
stages its writes (:class:`forcestate.io.atomic.OutputTransaction`);
:func:`interruptible` turns SIGTERM into an exception the CLI reports like SIGINT;
:func:`say` holds a command's summary until its outputs are committed
(:func:`summary_after_commit`), and a reader of standard output that went away (a
broken pipe, ``| head``) never undoes the outputs.
"""

from __future__ import annotations

import argparse
import contextvars
import io
import math
import os
import signal
import sys
import threading
from contextlib import contextmanager
from pathlib import Path

from forcestate.errors import InputError

SMALLEST_NORMAL = 2.2250738585072014e-308
MAX_BINS = 1000  # a map of 1000 x 1000 cells: 8 MB a statistic
MAX_CHUNK = 1 << 30
BYTES_PER_SIMULATED_SAMPLE = 8 * 24  # the simulator's and sensor model's arrays


def number(low=None, high=None, *, low_open=False, high_open=False, integer=False):
    """An argparse type: a finite number in [low, high] (``low_open``: low excluded)."""

    def parse(text: str):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{text}' is not a number") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"'{text}' is not finite")
        if value != 0 and abs(value) < SMALLEST_NORMAL:
            raise argparse.ArgumentTypeError(f"{text} is below the smallest normal double")
        if integer:
            if value != int(value):
                raise argparse.ArgumentTypeError(f"'{text}' is not a whole number")
            value = int(value)
        outside = (low is not None and (value < low or (low_open and value == low))) or (
            high is not None and (value > high or (high_open and value == high))
        )
        if outside:
            raise argparse.ArgumentTypeError(f"{text} is out of range; allowed: {describe()}")
        return value

    def describe() -> str:
        left = "" if low is None else f"{'>' if low_open else '>='} {low:g}"
        right = "" if high is None else f"{'<' if high_open else '<='} {high:g}"
        return " and ".join(part for part in (left, right) if part) or "any finite number"

    parse.__name__ = "integer" if integer else "number"
    parse.describe = describe
    return parse


POSITIVE = number(0, low_open=True)
NON_NEGATIVE = number(0)
FRACTION = number(0, 1, high_open=True)
FRACTION_OPEN = number(0, 1, low_open=True, high_open=True)
PROBABILITY = number(0, 1, low_open=True, high_open=True)
FINITE = number()
BINS = number(2, MAX_BINS, integer=True)
MASS = number(1e-12, 1e12)  # [kg]: beyond, M x'' and its squares overflow
PLAN_MASS = number(1e-9, 1e9)  # [kg] a joint's moving mass, wide enough for any rig
PLAN_STIFFNESS = number(1e-6, 1e15)  # [N/m]
PLAN_DISPLACEMENT = number(1e-12, 10.0)  # [m]
CHUNK = number(16, MAX_CHUNK, integer=True)
SEED = number(0, 2**63 - 1, integer=True)


def batch_terms(text: str) -> str:
    """An argparse type: ``batch --terms``, a list of term names (``auto`` refused).

    The pooled fit adds up every record's sufficient statistics of one term list; a
    selection per record may choose different lists, which cannot be added up, and
    would be found only after every record had been identified.
    """
    if [name.strip() for name in text.split(",") if name.strip()] == ["auto"]:
        raise argparse.ArgumentTypeError(
            "'auto' cannot be pooled: batch adds up every record's fit statistics of one "
            "term list, and each record's own selection may choose a different one; give "
            "the terms (e.g. those 'forcestate identify RECORD --terms auto' chooses), or "
            "select on all records at once with 'forcestate identify A B ... --terms auto'"
        )
    return text


batch_terms.describe = lambda: "comma-separated term names (not auto)"


def ranged(help_text: str, kind) -> str:
    """``help_text`` with the allowed range appended."""
    return f"{help_text}; allowed: {kind.describe()}".replace("%", "%%")


def memory_bytes() -> int:
    """The machine's physical memory [bytes] (8 GiB when it cannot be told)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 8 << 30


def check_simulated_samples(n_samples: float, what: str) -> int:
    """Refuse a simulation longer than half the memory holds (its arrays included)."""
    limit = memory_bytes() // 2 // BYTES_PER_SIMULATED_SAMPLE
    if not n_samples >= 16:
        raise InputError(f"{what} gives {n_samples:.3g} samples; at least 16 are needed")
    if n_samples > limit:
        raise InputError(
            f"{what} gives {n_samples:.3g} samples; at most {limit:.3g} fit in this "
            "machine's memory (lower --cycles or --sample-rate)"
        )
    return int(n_samples)


FILE_OUTPUTS = {  # command -> (option, attribute) of every output file
    "simulate": (("--out", "out"),),
    "identify": (("--json", "json"), ("--map-csv", "map_csv"), ("--report", "report")),
    "reconstruct": (("--json", "json"), ("--out", "out")),
    "memory": (("--json", "json"), ("--report", "report")),
    "batch": (("--json", "json"),),
    "plan": (("--json", "json"),),
}
FOLDER_OUTPUTS = {"identify": (("--plots", "plots"),), "demo": (("--out", "out"),)}
EXPECTED_SUFFIXES = {
    "--json": (".json",),
    "--map-csv": (".csv", ".txt", ".tsv"),
    "--report": (".html", ".htm"),
}
INPUT_ATTRIBUTES = ("data", "model", "channel_map", "input")


def _inputs(args) -> list:
    paths = []
    for name in INPUT_ATTRIBUTES:
        value = getattr(args, name, None)
        paths += value if isinstance(value, list) else ([value] if value else [])
    return [str(p) for p in paths]


DIGESTED_COMMANDS = ("identify", "reconstruct")  # their --json lists the inputs' SHA-256


def input_digests(args):
    """A context hashing the inputs in a background thread while the command runs,
    when its ``--json`` will list their SHA-256 (:func:`forcestate.io.provenance.
    digests_in_background`); a context doing nothing otherwise."""
    from contextlib import nullcontext

    if args.command not in DIGESTED_COMMANDS or getattr(args, "json", None) is None:
        return nullcontext()
    from forcestate.io.provenance import digests_in_background

    return digests_in_background(_inputs(args))


def output_transaction(args):
    """The checked outputs of a command as a transaction (nothing written yet).

    Refuses a missing parent folder, a folder where a file is meant, a device, FIFO
    or link to one, two options naming one file, and an output that is an input.
    """
    from forcestate.io.atomic import STDOUT, OutputTransaction

    files = {opt: getattr(args, attr, None) for opt, attr in FILE_OUTPUTS.get(args.command, ())}
    folders = {opt: getattr(args, attr, None) for opt, attr in FOLDER_OUTPUTS.get(args.command, ())}
    if any(str(value) == STDOUT for value in files.values() if value is not None):
        args.quiet = True  # standard output carries the result, not the summary
    return OutputTransaction(files, folders, _inputs(args))


def extension_warnings(args) -> list:
    """An output whose extension does not match what is written into it."""
    out = []
    for option, attribute in FILE_OUTPUTS.get(args.command, ()):
        value = getattr(args, attribute, None)
        if value is None or str(value) == "-":
            continue
        expected = EXPECTED_SUFFIXES.get(option)
        if args.command in ("reconstruct",) and option == "--out":
            expected = (".csv", ".txt", ".tsv")
        if args.command == "simulate":
            expected = (".csv", ".txt", ".tsv", ".npz", ".h5", ".hdf5")
        suffix = Path(value).suffix.lower()
        if expected and suffix not in expected:
            kind = {".json": "JSON", ".html": "HTML", ".htm": "HTML"}.get(expected[0], "CSV")
            out.append(
                f"{option} {value}: the extension '{suffix}' is not {kind}; {kind} is written"
            )
    return out


def duplicate_warnings(paths, command: str) -> list:
    """The same record named twice (by path or by a link to it)."""
    seen, out = {}, []
    for path in paths:
        key = os.path.realpath(path)
        if key in seen:
            out.append(f"{command}: {path} is the same record as {seen[key]}; it is counted twice")
        else:
            seen[key] = path
    return out


def warn(messages) -> None:
    """Print each warning as one line on stderr."""
    for message in messages:
        print(f"forcestate: warning: {message}", file=sys.stderr)


def key_values(items, what: str) -> dict:
    """``NAME=VALUE`` options (``--shape``, ``--term``) as a dict of floats."""
    out = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep:
            raise InputError(f"{what} '{item}' must be NAME=VALUE")
        if name.strip() in out:
            raise InputError(f"{what} {name.strip()} is given twice; give it once")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise InputError(f"{what} '{item}': '{value}' is not a number") from None
        if not math.isfinite(out[name.strip()]):
            raise InputError(f"{what} '{item}': the value must be finite")
    return out


def shape_values(args) -> dict:
    """``--shape NAME=VALUE`` values, each in its physical range."""
    from forcestate.model import check_shape_value
    from forcestate.terms import SHAPE_PARAMETERS

    shape = key_values(args.shape, "--shape")
    for name, value in shape.items():
        if name not in SHAPE_PARAMETERS:
            raise InputError(
                f"--shape {name}: unknown shape parameter; valid: {', '.join(SHAPE_PARAMETERS)}"
            )
        check_shape_value(name, value, source="--shape")
    return shape


_PENDING_SUMMARY = contextvars.ContextVar("forcestate_pending_summary", default=None)


def silence_stdout() -> None:
    """Standard output goes to the null device from here on: its reader went away.

    The descriptor itself is redirected (not only ``sys.stdout`` replaced), so the text
    still buffered and every later write, also the interpreter's flush at exit, succeed.
    """
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, sys.stdout.fileno())
    except (AttributeError, ValueError, OSError, io.UnsupportedOperation):
        sys.stdout = open(os.devnull, "w")  # no descriptor: a stand-in
    finally:
        os.close(devnull)


def print_stdout(text: str) -> None:
    """Print ``text`` on standard output; a reader that went away is not an error."""
    try:
        print(text, flush=True)
    except BrokenPipeError:
        silence_stdout()


def say(text: str, *, now: bool = False) -> None:
    """Print a command's ``text`` on standard output once its outputs are on disk.

    Inside :func:`summary_after_commit` the text waits until the run's output
    transaction has committed; ``now`` prints at once (a note before long work).  A
    broken pipe never raises: the run goes on and writes its outputs.
    """
    pending = _PENDING_SUMMARY.get()
    if pending is None or now:
        print_stdout(text)
    else:
        pending.append(text)


@contextmanager
def summary_after_commit():
    """While inside, :func:`say` holds its texts; they are printed when the block ends
    without an exception (after the output transaction inside it has committed), and
    dropped with an error (no output was written)."""
    pending = []
    token = _PENDING_SUMMARY.set(pending)
    try:
        yield
    finally:
        _PENDING_SUMMARY.reset(token)
    for text in pending:
        print_stdout(text)


class Terminated(BaseException):
    """SIGTERM arrived (a BaseException, as KeyboardInterrupt: no ``except Exception`` eats it)."""


def _raise_terminated(signum, frame):
    raise Terminated()


@contextmanager
def interruptible():
    """While inside, SIGTERM raises :class:`Terminated` (SIGINT raises KeyboardInterrupt)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    if signal.getsignal(signal.SIGTERM) is signal.SIG_IGN:  # the caller wants it ignored
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
