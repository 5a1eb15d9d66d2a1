"""The path a user runs, timed: the CLI with default options in a fresh process, and
``forcestate.identify`` with its defaults in process against PySINDy and numpy.

Part of :mod:`benchmarks.scale` (which runs it first); alone::

    python benchmarks/user_path.py                    # 1e6 samples, .npz and .csv
    python benchmarks/user_path.py --sizes 1e6,1e7    # adds the 1e7-sample records
    python benchmarks/user_path.py --hdf5 1e8         # and a 1e8-sample HDF5 (streamed)
    python benchmarks/user_path.py --daq 5e7          # and a DAQ's HDF5 read with --channel

Start-up rows: ``forcestate --version`` and ``import forcestate``, fresh processes.

CLI rows: ``forcestate identify REC --mass 0.9 --terms k1,b1,k3,f_f --json r.json``
(also ``--terms auto`` and ``--fit-mass`` on the .npz), wall time of the whole process
(interpreter start, imports, reading, identification, JSON), its CPU seconds (user + sys
from the child's rusage; the machine may be shared, so compare CPU) and its peak RSS
(VmHWM read by the process at exit), each the median of ``--repeat`` runs (default 3) in
a fresh process each, with the 1-minute load average at the row's start and end; the
records hold time, force, acceleration and displacement (benchmarks.scale's noisy
prescribed motion).  The children run with the user's ordinary environment for
bytecode: ``PYTHONDONTWRITEBYTECODE`` (set in the developers' shells, where it makes
every fresh process compile forcestate's ~60 modules, 0.05-0.1 CPU-s) is dropped from
their environment, and forcestate's modules are compiled once before the first timing
(:mod:`benchmarks.cli_timing`), as an installed package has its ``.pyc`` files.

In-process rows, one fresh process, the same 1e6-sample record loaded once; each method's
first call (which pays what loads lazily: numba's cached kernels, PySINDy's first-use
costs) and the median of ``--repeat`` calls after it:
``forcestate.identify(recording, mass=0.9, terms="k1,b1,k3,f_f")`` (defaults: smoother,
gain restoration, batch-means uncertainty); PySINDy 2 on states [x, x'] with the force
as control, the velocity from PySINDy's own finite differences of x,
``STLSQ(threshold=0, normalize_columns=True)``, library [x, x^3 | x', sign(x') | u];
numpy ``lstsq`` on the column-scaled design [x, x', x^3, sign(x')] with x', x'' from
``numpy.gradient``.  Each peer's time includes its differentiation.  Parameters of the
peers use the given mass (k = -M xi).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cli_timing import user_environment, warm_bytecode
from scale import MASS, RATE, TERMS, TRUTH, errors, noisy, write_hdf5

DATA = Path(tempfile.gettempdir()) / "forcestate-user-path"
CLI = (
    "import sys\n"
    "from forcestate.cli import main\n"
    "code = main(sys.argv[1:])\n"
    "peak = [l for l in open('/proc/self/status') if l.startswith('VmHWM')][0].split()[1]\n"
    "print('PEAK_KB', peak, file=sys.stderr)\n"
    "sys.exit(code)\n"
)


# a DAQ's HDF5: the rig's dataset names and units, read with --channel (role: name, unit,
# stored value per SI value)
DAQ_CHANNELS = {
    "force": ("Load", "kN", 1e-3),
    "acceleration": ("Accel Z", "g", 1 / 9.80665),
    "displacement": ("LVDT", "mm", 1e3),
}
DAQ_OPTIONS = tuple(
    option
    for role, (name, _, _) in DAQ_CHANNELS.items()
    for option in ("--channel", f"{role}={name}")
)


def write_daq(n: int, path: Path, chunk: int = 1 << 20) -> Path:
    """The benchmark record as a DAQ would write it (:data:`DAQ_CHANNELS`), chunk by chunk."""
    import h5py

    part = path.with_suffix(".part")
    with h5py.File(part, "w") as handle:
        handle.attrs["sample_rate"] = RATE
        sets = {}
        for role, (name, unit, _) in DAQ_CHANNELS.items():
            sets[role] = handle.create_dataset(name, shape=(n,), dtype="f8", chunks=(chunk,))
            sets[role].attrs["unit"] = unit
        for lo in range(0, n, chunk):
            for role, values in noisy(lo, min(lo + chunk, n), seed=11).items():
                sets[role][lo : lo + values.size] = values * DAQ_CHANNELS[role][2]
    part.replace(path)
    return path


def record(n: int, suffix: str) -> Path:
    """The benchmark record of ``n`` samples as .npz, .csv, .h5 or a DAQ's .h5 (``.daq.h5``,
    :func:`write_daq`), written once."""
    path = DATA / f"rec{n}{suffix}"
    if path.is_file():
        return path
    DATA.mkdir(parents=True, exist_ok=True)
    if suffix == ".daq.h5":
        return write_daq(n, path)
    if suffix == ".h5":
        return write_hdf5(n, path)
    columns = {"time": np.arange(n) / RATE, **noisy(0, n, seed=7)}
    if suffix == ".npz":
        np.savez(path, **columns)
    else:
        import pyarrow as pa
        from pyarrow import csv

        csv.write_csv(pa.table(columns), path)
    return path


def _run_once(path: Path, extra: tuple) -> dict:
    """One ``forcestate identify`` in a fresh process: wall, CPU, peak RSS, JSON values."""
    out = DATA / "result.json"
    args = ["identify", str(path), "--terms", TERMS, "--json", str(out), "--quiet", *extra]
    if "--fit-mass" not in extra:
        args[2:2] = ["--mass", str(MASS)]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-c", CLI, *args],
        capture_output=True,
        text=True,
        check=False,
        env=user_environment(),
    )
    seconds = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    peak = [line for line in done.stderr.splitlines() if line.startswith("PEAK_KB")]
    if done.returncode != 0 or not peak:
        return {"error": done.stderr.strip().splitlines()[-1:]}
    result = json.loads(out.read_text())
    values = {k: p["value"] for k, p in result["parameters"].items() if k in TRUTH}
    return {
        "seconds": seconds,
        "cpu_seconds": cpu,
        "peak_rss_mb": int(peak[0].split()[1]) / 1024,
        "values": values,
    }


def run_cli(path: Path, extra: tuple = (), repeat: int = 3) -> dict:
    """``forcestate identify`` in ``repeat`` fresh processes: the median of each of wall,
    CPU (user + sys) and peak RSS, every run's values, the load average (1 min) at the
    start and the end."""
    load_start = os.getloadavg()[0]
    runs = [_run_once(path, extra) for _ in range(repeat)]
    failed = [run for run in runs if "error" in run]
    if failed:
        return failed[0]
    medians = {
        key: float(np.median([run[key] for run in runs]))
        for key in ("seconds", "cpu_seconds", "peak_rss_mb")
    }
    return {
        **medians,
        "runs": [{k: run[k] for k in medians} for run in runs],
        "input_mb": path.stat().st_size / 2**20,
        "load": load_start,
        "load_end": os.getloadavg()[0],
        "values": runs[len(runs) // 2]["values"],
    }


STARTUP = {
    "forcestate --version": (
        "-c",
        "import sys; from forcestate.cli import main; sys.exit(main(['--version']))",
    ),
    "import forcestate": ("-c", "import forcestate"),
}


def start_up(repeat: int = 3) -> dict:
    """Wall seconds of ``forcestate --version`` and ``import forcestate`` in fresh processes
    (the median of ``repeat``; the issue's floor is 0.5 s for each)."""
    medians = {}
    for name, command in STARTUP.items():
        walls = []
        for _ in range(repeat):
            start = time.perf_counter()
            subprocess.run(
                [sys.executable, *command], check=True, capture_output=True, env=user_environment()
            )
            walls.append(time.perf_counter() - start)
        medians[name] = float(np.median(walls))
    return medians


def _since(start: float, cpu: float) -> tuple:
    """(wall, CPU) seconds since ``start`` (perf_counter) and ``cpu`` (process_time)."""
    return time.perf_counter() - start, time.process_time() - cpu


def _timed(job, repeat: int) -> tuple:
    """(first call's wall, median wall and CPU of the ``repeat`` calls after it, result)."""
    start, cpu = time.perf_counter(), time.process_time()
    found = job()
    first = _since(start, cpu)[0]
    walls, cpus = [], []
    for _ in range(max(int(repeat), 1)):
        start, cpu = time.perf_counter(), time.process_time()
        found = job()
        wall, cpu = _since(start, cpu)
        walls.append(wall)
        cpus.append(cpu)
    return first, float(np.median(walls)), float(np.median(cpus)), found


def in_process(n: int, repeat: int = 3) -> list:
    """forcestate.identify, PySINDy and numpy lstsq on one record, in this process: each
    method's first call (what loads lazily: numba's cached kernels, PySINDy's and
    scikit-learn's first-use costs) and the median of the ``repeat`` calls after it."""
    import pysindy as ps

    import forcestate

    with np.load(record(n, ".npz")) as archive:
        data = {k: archive[k] for k in ("force", "acceleration", "displacement")}

    def ours():
        rec = forcestate.Recording.from_arrays(sample_rate=RATE, **data)
        return forcestate.identify(rec, mass=MASS, terms=TERMS).model.values()

    x, force = data["displacement"], data["force"]

    def pysindy():
        v = ps.FiniteDifference()._differentiate(x[:, None], 1.0 / RATE)[:, 0]
        library = ps.GeneralizedLibrary(
            [
                ps.CustomLibrary([lambda z: z, lambda z: z**3], ["{}", "{}^3"]),
                ps.CustomLibrary([lambda z: z, lambda z: np.sign(z)], ["{}", "sign({})"]),
                ps.CustomLibrary([lambda z: z], ["{}"]),
            ],
            inputs_per_library=[[0], [1], [2]],
        )
        model = ps.SINDy(
            feature_library=library, optimizer=ps.STLSQ(threshold=0.0, normalize_columns=True)
        )
        model.fit(np.column_stack([x, v]), t=1.0 / RATE, u=force)
        xi = model.coefficients()[1]  # x'' = xi . [x, x^3, x', sign(x'), u]
        return dict(zip(("k1", "k3", "b1", "f_f"), (-MASS * xi[:4]).tolist(), strict=True))

    def lstsq():
        v = np.gradient(x, 1.0 / RATE)
        a = np.gradient(v, 1.0 / RATE)
        design = np.column_stack([x, v, x**3, np.sign(v)])
        scale = np.sqrt(np.mean(design**2, axis=0))
        coef = np.linalg.lstsq(design / scale, force - MASS * a, rcond=None)[0] / scale
        return dict(zip(("k1", "b1", "k3", "f_f"), coef.tolist(), strict=True))

    jobs = {
        "forcestate.identify (defaults)": ours,
        "pysindy (own derivatives)": pysindy,
        "numpy lstsq (gradient)": lstsq,
    }
    out = []
    for name, job in jobs.items():
        first, seconds, cpu_seconds, found = _timed(job, repeat)
        values = {k: float(found[k]) for k in TRUTH}
        out.append(
            {
                "method": name,
                "n": n,
                "first_call_seconds": first,
                "seconds": seconds,
                "cpu_seconds": cpu_seconds,
                "errors": errors(values),
            }
        )
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sizes", default="1e6", help="comma-separated record lengths")
    parser.add_argument(
        "--hdf5", type=float, default=0, help="also an HDF5 record of this length (e.g. 1e8)"
    )
    parser.add_argument(
        "--daq",
        type=float,
        default=0,
        help="also a DAQ's HDF5 record of this length, read with --channel (e.g. 5e7)",
    )
    parser.add_argument(
        "--repeat", type=int, default=3, help="fresh-process runs of each CLI row (median)"
    )
    parser.add_argument("--worker", type=float, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        print(json.dumps(in_process(int(args.worker), args.repeat)))
        return 0
    warm_bytecode()  # forcestate's .pyc files, as an installed package has them
    print(
        f"CLI, default options, fresh process, median of {args.repeat} runs (wall includes "
        "start-up and imports; CPU = user + sys; load = 1-min average at the row's start "
        "and end)"
    )
    print(
        f"{'record':<22} {'options':<16} {'wall s':>7} {'CPU s':>6} {'peak MB':>8} "
        f"{'input MB':>8} {'load':>9}  max |rel. error|"
    )
    rows = []
    jobs = []
    for n in (int(float(s)) for s in args.sizes.split(",") if s):
        runs = [(".npz", ()), (".csv", ())]
        if n <= 1_000_000:
            runs += [(".npz", ("--terms", "auto")), (".npz", ("--fit-mass",))]
        jobs += [(n, suffix, extra) for suffix, extra in runs]
    if args.hdf5:
        jobs.append((int(args.hdf5), ".h5", ()))
    if args.daq:
        jobs.append((int(args.daq), ".daq.h5", DAQ_OPTIONS))
    for n, suffix, extra in jobs:
        options = "--channel x3" if extra == DAQ_OPTIONS else " ".join(extra) or "default"
        row = run_cli(record(n, suffix), extra, args.repeat)
        row.update(n=n, format=suffix, options=options)
        rows.append(row)
        if "error" in row:
            print(f"{n:>9.0e} {suffix:<12} {options:<16} error: {row['error']}")
            continue
        worst = max((errors(row["values"]) or {"-": float("nan")}).values(), default=0)
        print(
            f"{n:>9.0e} {suffix:<12} {options:<16} {row['seconds']:7.2f} "
            f"{row['cpu_seconds']:6.2f} {row['peak_rss_mb']:8.0f} {row['input_mb']:8.0f} "
            f"{row['load']:4.1f}-{row['load_end']:<4.1f}  {worst:.2e}"
        )
    startup = start_up(args.repeat)
    print(f"\nStart-up, fresh process, median of {args.repeat} (floor 0.5 s each)")
    for name, seconds in startup.items():
        print(f"{name:<32} {seconds:6.2f} s")
    done = subprocess.run(
        [sys.executable, __file__, "--worker", "1e6", "--repeat", str(args.repeat)],
        capture_output=True,
        text=True,
        check=False,
        env=user_environment(),
    )
    peers = json.loads(done.stdout.strip().splitlines()[-1]) if done.returncode == 0 else []
    print(
        f"\nIn process, 1e6 samples: first call, then the median of {args.repeat} calls after "
        "it (peers' times include their differentiation; ratios to forcestate's)"
    )
    first = peers[0]["first_call_seconds"] if peers else float("nan")
    reference = peers[0]["seconds"] if peers else float("nan")
    for row in peers:
        errs = " ".join(f"{k} {v:.2e}" for k, v in row["errors"].items())
        print(
            f"{row['method']:<32} first {row['first_call_seconds']:6.2f} s "
            f"x{row['first_call_seconds'] / first:5.2f} | {row['seconds']:6.2f} s "
            f"(CPU {row['cpu_seconds']:5.2f} s) x{row['seconds'] / reference:5.2f}  {errs}"
        )
    results = Path(__file__).resolve().parent / "results"
    results.mkdir(exist_ok=True)
    (results / "user_path.json").write_text(
        json.dumps({"cli": rows, "start_up": startup, "in_process": peers})
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
