"""Performance and scale: identify on 1e5..1e7 samples, peers, simulation, 1e8 from HDF5.

First, what a user runs (:mod:`benchmarks.user_path`): ``forcestate identify`` with its
default options in a fresh process on .npz and .csv records (wall with start-up, peak
RSS), and ``forcestate.identify`` with its defaults in process against PySINDy and numpy
on the same record, each peer doing its own differentiation (``--user-sizes``).  The
rows below that time the streaming engine's kernels on given states.

Every measurement runs in a fresh subprocess that loads the input arrays (three
float64 .npy files: force, acceleration, displacement) and reports its wall time
and peak resident memory (``VmHWM`` of /proc/self/status, which includes the
interpreter and the loaded inputs; ``ru_maxrss`` is not used because Linux carries
the parent's high-water mark into a forked child); the ratio column divides it by
the bytes of the three input arrays.  Times exclude loading the inputs and a warm-up call on 1e4
samples (numba's cached JIT load).  The children run without ``PYTHONDONTWRITEBYTECODE``
(set in the developers' shells; a user's installed package loads its ``.pyc`` files) and
forcestate's modules are compiled once before the first timing
(:mod:`benchmarks.cli_timing`).

Data: prescribed motion x(t) = X env(t) sin(2 pi f t) (f = 10 Hz, fs = 1 kHz, a
raised-cosine envelope every 20 s), x', x'' analytic, F = M x'' + k1 x + b1 x' +
k3 x^3 + f_f sign(x') exactly, then 0.5 % white noise on F, a and x (seeded).

Peers get the states forcestate's observer estimated (untimed) and the same used
samples (start-up and |x'| < 5 % max |x'| removed); only their fit is timed, so
forcestate's time (estimation + map + fit) is compared against the peers' fit alone.

    python benchmarks/scale.py                # sizes 1e5, 1e6, 1e7 and the simulation
    python benchmarks/scale.py --hdf5 1e8     # also a 1e8-sample HDF5 record (CLI + stream)
    python benchmarks/scale.py --methods forcestate-stream-smoother --sizes 1e6
    # an older tree beside the current one: git archive REV src | tar -x -C /tmp/old
    python benchmarks/scale.py --sizes 1e6 --baseline-src /tmp/old/src \
        --methods forcestate-stream,forcestate-stream@base,pysindy

Columns: wall and CPU seconds (CPU of the whole process, all threads), the 1-minute
load average when the run started (the machine may be shared; compare rows of one
run), peak RSS.  ``forcestate-stream`` uses ``--workers`` threads (default 2),
``forcestate-stream-1t`` one.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cli_timing import user_environment, warm_bytecode

TRUTH = {"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10, "f_f": 5.0}
MASS = 0.9
RATE, FREQUENCY, AMPLITUDE, LOBE = 1000.0, 10.0, 1.0e-3, 20.0
NOISE = 0.005
TEST_FREQUENCY = 10.5
TERMS = "k1,b1,k3,f_f"
RESULTS = Path(__file__).resolve().parent / "results"
DATA = Path(tempfile.gettempdir()) / "forcestate-bench"


def motion(start: int, stop: int) -> tuple:
    """Exact x [m], x' [m/s], x'' [m/s^2] and F [N] of samples start:stop."""
    t = np.arange(start, stop) / RATE
    w, e = 2 * np.pi * FREQUENCY, 2 * np.pi / LOBE
    env, d_env, dd_env = (
        0.5 * (1 - np.cos(e * t)),
        0.5 * e * np.sin(e * t),
        0.5 * e**2 * np.cos(e * t),
    )
    s, c = np.sin(w * t), np.cos(w * t)
    x = AMPLITUDE * env * s
    v = AMPLITUDE * (d_env * s + env * w * c)
    a = AMPLITUDE * (dd_env * s + 2 * d_env * w * c - env * w**2 * s)
    force = MASS * a + TRUTH["k1"] * x + TRUTH["b1"] * v + TRUTH["k3"] * x**3
    force += TRUTH["f_f"] * np.sign(v)
    return x, v, a, force


def noisy(start: int, stop: int, seed: int) -> dict:
    """Measured force, acceleration, displacement with NOISE x RMS white noise."""
    x, _, a, force = motion(start, stop)
    rng = np.random.default_rng([seed, start])
    rms = {"force": 60.0, "acceleration": 2.0, "displacement": 4.3e-4}  # of the full record
    out = {}
    for name, value in (("force", force), ("acceleration", a), ("displacement", x)):
        out[name] = value + NOISE * rms[name] * rng.standard_normal(value.size)
    return out


def write_hdf5(n: int, path: Path, chunk: int = 1 << 20) -> Path:
    """An HDF5 record in the streaming layout, written chunk by chunk (bounded memory)."""
    import h5py

    part = path.with_suffix(".part")
    with h5py.File(part, "w") as handle:
        handle.attrs["sample_rate"] = RATE
        sets = {
            name: handle.create_dataset(name, shape=(n,), dtype="f8", chunks=(chunk,))
            for name in ("force", "acceleration", "displacement")
        }
        for lo in range(0, n, chunk):
            for name, values in noisy(lo, min(lo + chunk, n), seed=11).items():
                sets[name][lo : lo + values.size] = values
    part.replace(path)
    return path


def write_npy(n: int) -> Path:
    folder = DATA / f"n{n}"
    if not (folder / "displacement.npy").is_file():
        folder.mkdir(parents=True, exist_ok=True)
        for name, values in noisy(0, n, seed=7).items():
            np.save(folder / f"{name}.npy", values)
    return folder


def peak_rss_mb() -> float:
    """Peak resident memory of this process [MiB] (VmHWM; ru_maxrss where /proc is absent)."""
    try:
        with open("/proc/self/status") as handle:
            for line in handle:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def errors(values: dict) -> dict:
    return {k: abs(values[k] / TRUTH[k] - 1.0) for k in TRUTH}


def _used_states(data):
    from forcestate.estimation import estimate_states
    from forcestate.fit.linear import sample_mask
    from forcestate.recording import Recording

    rec = Recording.from_arrays(sample_rate=RATE, **data)
    states = estimate_states(rec, "observer", test_frequency=TEST_FREQUENCY)
    used = sample_mask(states.velocity, TERMS.split(","), settle_samples=states.settle_samples)
    ft = data["force"] - MASS * states.acceleration
    return states.displacement[used], states.velocity[used], ft[used]


def run_method(method: str, data: dict, workers: int = 2) -> dict:
    """Time one method on loaded arrays; returns seconds and parameter values.

    ``forcestate-stream`` runs with ``workers`` threads (``forcestate-stream-1t``: one);
    in-memory records whose states fit the cache (64 MiB, up to 2e6 samples) run on one
    span per thread (:mod:`forcestate.stream.spans`), longer ones chunk by chunk.
    """
    from forcestate import stream

    if method in ("forcestate-stream", "forcestate-stream-1t"):
        threads = 1 if method.endswith("-1t") else workers
        small = {k: v[:10_000] for k, v in data.items()}
        for cache_bytes in (64 << 20, 0):  # load both paths' kernels: spans and chunk walk
            stream.identify_arrays(
                **small,
                sample_rate=RATE,
                mass=MASS,
                terms=TERMS,
                test_frequency=10,
                workers=threads,
                chunk_size=4096,
                cache_bytes=cache_bytes,
            )
        start, cpu = time.perf_counter(), time.process_time()
        result = stream.identify_arrays(
            **data,
            sample_rate=RATE,
            mass=MASS,
            terms=TERMS,
            test_frequency=TEST_FREQUENCY,
            chunk_size=1 << 16,
            workers=threads,
        )
        return {
            "seconds": time.perf_counter() - start,
            "cpu_seconds": time.process_time() - cpu,
            "values": result.model.values(),
        }
    if method == "forcestate-stream-smoother":  # the package's default estimator, streamed
        start = time.perf_counter()
        result = stream.identify_arrays(
            **data, sample_rate=RATE, mass=MASS, terms=TERMS, estimator="smoother"
        )
        return {"seconds": time.perf_counter() - start, "values": result.model.values()}
    if method == "forcestate-pipeline":
        from forcestate.pipeline import identify
        from forcestate.recording import Recording

        start = time.perf_counter()
        rec = Recording.from_arrays(sample_rate=RATE, **data)
        result = identify(
            rec,
            mass=MASS,
            terms=TERMS,
            estimator="observer",
            estimator_options={"test_frequency": TEST_FREQUENCY},
            uncertainty=False,
        )
        return {"seconds": time.perf_counter() - start, "values": result.model.values()}
    x, v, ft = _used_states(data)
    del data
    if method == "numpy-lstsq":
        start, cpu = time.perf_counter(), time.process_time()
        design = np.column_stack([x, v, x**3, np.sign(v)])
        coef = np.linalg.lstsq(design, ft, rcond=None)[0]
        seconds = time.perf_counter() - start
        return {
            "seconds": seconds,
            "cpu_seconds": time.process_time() - cpu,
            "values": dict(zip(TRUTH, coef.tolist(), strict=True)),
        }
    if method == "pysindy":
        import pysindy as ps

        start, cpu = time.perf_counter(), time.process_time()
        library = ps.GeneralizedLibrary(
            [
                ps.CustomLibrary([lambda z: z, lambda z: z**3], ["{}", "{}^3"]),
                ps.CustomLibrary([lambda z: z, lambda z: np.sign(z)], ["{}", "sign({})"]),
            ],
            inputs_per_library=[[0], [1]],
        )
        model = ps.SINDy(
            feature_library=library, optimizer=ps.STLSQ(threshold=0.05, normalize_columns=True)
        )
        # x_dot of the velocity equation given as the transmitted force
        model.fit(np.column_stack([x, v]), t=1.0 / RATE, x_dot=np.column_stack([v, ft]))
        seconds = time.perf_counter() - start
        coef = model.coefficients()[1]  # features: x, x^3, v, sign(v)
        values = {"k1": coef[0], "k3": coef[1], "b1": coef[2], "f_f": coef[3]}
        return {
            "seconds": seconds,
            "cpu_seconds": time.process_time() - cpu,
            "values": {k: float(c) for k, c in values.items()},
        }
    raise SystemExit(f"unknown method {method}")


def worker(method: str, n: int, workers: int = 2) -> None:
    folder = write_npy(n)
    if method.startswith("forcestate"):
        from forcestate import stream  # noqa: F401  (imports counted in the baseline)
    baseline = peak_rss_mb()
    data = {
        name: np.load(folder / f"{name}.npy") for name in ("force", "acceleration", "displacement")
    }
    input_bytes = sum(v.nbytes for v in data.values())
    out = run_method(method, data, workers)
    out["peak_rss_mb"] = peak_rss_mb()
    out["input_mb"] = input_bytes / 2**20
    out["baseline_mb"] = baseline
    print(json.dumps(out))


def measure(
    method: str, n: int, timeout: float = 900, workers: int = 2, baseline: str = ""
) -> dict:
    """One fresh-process run; ``METHOD@base`` runs METHOD on the source tree ``baseline``."""
    name, _, tag = method.partition("@")
    env = user_environment()
    if tag:
        if not baseline:
            raise SystemExit(f"{method} needs --baseline-src")
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [baseline, env.get("PYTHONPATH")]))
    cmd = [sys.executable, __file__, "--worker", name, str(n), "--workers", str(workers)]
    load = os.getloadavg()[0]
    done = subprocess.run(
        cmd, capture_output=True, text=True, timeout=timeout, check=False, env=env
    )
    if done.returncode != 0:
        return {"method": method, "n": n, "error": done.stderr.strip().splitlines()[-1:]}
    out = json.loads(done.stdout.strip().splitlines()[-1])
    out.update(method=method, n=n, errors=errors(out["values"]), load=load)
    out["rss_ratio"] = out["peak_rss_mb"] / out["input_mb"]
    out["rss_over_baseline_ratio"] = (out["peak_rss_mb"] - out["baseline_mb"]) / out["input_mb"]
    return out


def simulation_throughput() -> list:
    """Steps per second of forcestate.simulate vs solve_ivp (Python right-hand side)."""
    from scipy.integrate import solve_ivp

    from forcestate.excitation import modulated_sine
    from forcestate.simulate import simulate

    params = {"k1": 1.0e5, "k3": 3.0e10, "f_f": 5.0, "b1": 20.0}
    ex = modulated_sine(FREQUENCY, 100.0, 40, RATE)
    simulate(params, MASS, ex.force[:200], RATE)
    start = time.perf_counter()
    sim = simulate(params, MASS, ex.force, RATE)
    seconds = time.perf_counter() - start
    rows = [
        {
            "method": "forcestate.simulate (numba RK4)",
            "samples": ex.force.size,
            "seconds": seconds,
            "steps_per_second": float(sim.substeps.sum() / seconds),
            "samples_per_second": ex.force.size / seconds,
        }
    ]
    n = 2000
    time_axis = np.arange(n) / RATE
    force = ex.force[:n]

    def rhs(t, y):
        f = np.interp(t, time_axis, force)
        x, v = y
        ft = params["k1"] * x + params["k3"] * x**3 + params["b1"] * v
        ft += params["f_f"] * np.tanh(v / 1e-5)
        return [v, (f - ft) / MASS]

    start = time.perf_counter()
    sol = solve_ivp(rhs, (0, time_axis[-1]), [0.0, 0.0], method="RK45", rtol=1e-8, atol=1e-12)
    seconds = time.perf_counter() - start
    rows.append(
        {
            "method": "scipy solve_ivp RK45 (Python rhs)",
            "samples": n,
            "seconds": seconds,
            "steps_per_second": (sol.t.size - 1) / seconds,
            "samples_per_second": n / seconds,
        }
    )
    return rows


def stream_hdf5(n: int, chunk: int = 1 << 20) -> dict:
    """Generate an n-sample HDF5 record chunk-wise in /tmp, stream it, check a subset."""

    free = shutil.disk_usage(tempfile.gettempdir()).free
    need = 3 * 8 * n * 1.2
    if free < need:
        return {"error": f"needs {need / 1e9:.1f} GB free in /tmp, {free / 1e9:.1f} GB available"}
    path = Path(tempfile.mkdtemp(prefix="forcestate-h5-")) / "record.h5"
    try:
        start = time.perf_counter()
        write_hdf5(n, path, chunk)
        generate = time.perf_counter() - start
        cmd = [sys.executable, __file__, "--stream-worker", str(path)]
        done = subprocess.run(
            cmd, capture_output=True, text=True, check=False, timeout=3600, env=user_environment()
        )
        if done.returncode != 0:
            return {"error": done.stderr.strip().splitlines()[-1:]}
        out = json.loads(done.stdout.strip().splitlines()[-1])
        out.update(n=n, generate_seconds=generate, file_gb=path.stat().st_size / 1e9)
        out["errors"] = errors(out["values"])
        return out
    finally:
        shutil.rmtree(path.parent, ignore_errors=True)


def stream_worker(path: str) -> None:
    import h5py

    from forcestate.pipeline import identify
    from forcestate.recording import Recording
    from forcestate.stream import identify_stream

    start = time.perf_counter()
    result = identify_stream(
        path, mass=MASS, terms=TERMS, chunk_size=1 << 20, test_frequency=TEST_FREQUENCY
    )
    seconds = time.perf_counter() - start
    rss = peak_rss_mb()
    subset = 1_000_000
    with h5py.File(path, "r") as handle:
        data = {name: handle[name][:subset] for name in ("force", "acceleration", "displacement")}
    memory = identify(
        Recording.from_arrays(sample_rate=RATE, **data),
        mass=MASS,
        terms=TERMS,
        estimator="observer",
        estimator_options={"test_frequency": TEST_FREQUENCY},
        uncertainty=False,
    ).model.values()
    sub_stream = identify_stream(
        _subset_source(data),
        mass=MASS,
        terms=TERMS,
        chunk_size=1 << 16,
        test_frequency=TEST_FREQUENCY,
    ).model.values()
    exact = max(abs(sub_stream[k] / memory[k] - 1) for k in memory)
    print(
        json.dumps(
            {
                "seconds": seconds,
                "peak_rss_mb": rss,
                "values": result.model.values(),
                "subset_in_memory": memory,
                "subset_stream_vs_memory_max_rel": exact,
            }
        )
    )


def _subset_source(data):
    from forcestate.stream import ArraySource

    return ArraySource(RATE, data["force"], data["acceleration"], data["displacement"])


def table(rows: list, sims: list, hdf5: dict | None) -> str:
    lines = [
        f"{'samples':>9} {'method':<20} {'wall s':>8} {'cpu s':>7} {'load':>5} {'peak RSS MB':>11} "
        f"{'RSS/input':>9} {'(-base)':>7}  " + "  ".join(f"{'err ' + k:>9}" for k in TRUTH)
    ]
    for r in rows:
        if "error" in r:
            lines.append(f"{r['n']:>9.0e} {r['method']:<20} failed: {r['error']}")
            continue
        errs = "  ".join(f"{r['errors'][k]:9.2e}" for k in TRUTH)
        lines.append(
            f"{r['n']:>9.0e} {r['method']:<20} {r['seconds']:8.3f} "
            f"{r.get('cpu_seconds', float('nan')):7.3f} {r['load']:5.2f} {r['peak_rss_mb']:11.0f} "
            f"{r['rss_ratio']:9.2f} {r['rss_over_baseline_ratio']:7.2f}  {errs}"
        )
    lines.append("")
    by_size = {}
    for r in rows:
        if "error" not in r:
            by_size.setdefault(r["n"], {})[r["method"]] = r["seconds"]
    for n, times in by_size.items():
        peer = times.get("pysindy")
        ratios = [
            f"{m} {peer / t:.1f}x"
            for m, t in times.items()
            if peer and m.startswith("forcestate-stream")
        ]
        if ratios:
            lines.append(f"{n:.0e}: pysindy wall / forcestate wall: " + ", ".join(ratios))
    lines.append("")
    for s in sims:
        lines.append(
            f"{s['method']:<36} {s['steps_per_second']:12.3g} steps/s "
            f"{s['samples_per_second']:12.3g} samples/s "
            f"({s['samples']} samples, {s['seconds']:.2f} s)"
        )
    if hdf5:
        lines.append("")
        if "error" in hdf5:
            lines.append(f"HDF5 streaming: {hdf5['error']}")
        else:
            errs = ", ".join(f"{k} {v:.2e}" for k, v in hdf5["errors"].items())
            lines.append(
                f"HDF5 {hdf5['n']:.0e} samples ({hdf5['file_gb']:.2f} GB): "
                f"{hdf5['seconds']:.1f} s, "
                f"peak RSS {hdf5['peak_rss_mb']:.0f} MB; errors {errs}; first 1e6 streamed vs "
                f"in-memory max rel diff {hdf5['subset_stream_vs_memory_max_rel']:.1e}"
            )
    return "\n".join(lines)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worker", nargs=2, metavar=("METHOD", "N"))
    parser.add_argument("--stream-worker", metavar="PATH")
    parser.add_argument("--sizes", default="1e5,1e6,1e7")
    parser.add_argument(
        "--repeat", type=int, default=3, help="runs of each method up to 1e6 samples (median)"
    )
    parser.add_argument("--hdf5", type=float, default=0, help="also stream an HDF5 record")
    parser.add_argument("--workers", type=int, default=2, help="threads of forcestate-stream")
    parser.add_argument("--no-simulation", action="store_true", help="skip the simulation rows")
    parser.add_argument(
        "--user-sizes",
        default="1e6",
        help="record lengths of the user-path rows (benchmarks/user_path.py; '' skips them)",
    )
    parser.add_argument(
        "--baseline-src",
        default="",
        help="source tree (e.g. an unpacked `git archive REV src`/src) for METHOD@base rows",
    )
    parser.add_argument(
        "--methods",
        default="forcestate-stream,forcestate-stream-1t,forcestate-pipeline,numpy-lstsq,pysindy",
    )
    args = parser.parse_args(argv)
    if args.worker:
        worker(args.worker[0], int(float(args.worker[1])), args.workers)
        return {}
    if args.stream_worker:
        stream_worker(args.stream_worker)
        return {}
    warm_bytecode()  # forcestate's .pyc files, as an installed package has them
    if args.user_sizes:  # first what a user runs: the CLI and the API with their defaults
        subprocess.run(
            [
                sys.executable,
                str(Path(__file__).with_name("user_path.py")),
                "--sizes",
                args.user_sizes,
                "--hdf5",
                str(args.hdf5),  # the CLI on the HDF5 record too (0: none)
                "--repeat",
                str(args.repeat),
            ],
            check=False,
            env=user_environment(),
        )
    rows = []
    for n in (int(float(s)) for s in args.sizes.split(",") if s):
        write_npy(n)
        for method in args.methods.split(","):
            repeat = args.repeat if n <= 10**6 else 1
            runs = [
                measure(method, n, workers=args.workers, baseline=args.baseline_src)
                for _ in range(repeat)
            ]
            runs.sort(key=lambda r: r.get("seconds", float("inf")))
            rows.append({**runs[len(runs) // 2], "repeats": [r.get("seconds") for r in runs]})
            print(rows[-1], flush=True)
    sims = [] if args.no_simulation else simulation_throughput()
    hdf5 = stream_hdf5(int(args.hdf5)) if args.hdf5 else None
    text = table(rows, sims, hdf5)
    print(text)
    RESULTS.mkdir(exist_ok=True)
    report = {
        "identify": rows,
        "simulation": sims,
        "hdf5": hdf5,
        "cpus": os.cpu_count(),
        "load_average": os.getloadavg(),
    }
    from forcestate.io import write_json

    write_json(RESULTS / "scale.json", report)
    return report


if __name__ == "__main__":
    main()
