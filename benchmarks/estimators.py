"""Benchmark of the state estimators: the paper's observer against the smoother (issue 3).

Run ``.venv/bin/python benchmarks/estimators.py``.  A simulated cubic joint (k1, b1, k3)
under the paper's modulated sinusoid is measured with 1 % white noise on every channel and
a 1 % accelerometer bias; for each sensor set the RMS errors of the estimated velocity and
acceleration are given relative to their RMS values (the observer only where it applies:
it needs acceleration and displacement).  Then the smoother's throughput on 10 million
samples of {a, x} and its speed against a per-sample Python Kalman smoother.  The results
are also written to ``benchmarks/results/estimators.json``.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # tiny matrices: threads only contend

import numpy as np

from forcestate.estimation import estimate_states, run_smoother, smoother_gains
from forcestate.excitation import modulated_sine
from forcestate.simulate import measure, simulate

MASS = 1.0
PARAMETERS = {"k1": 1e4, "b1": 2.0, "k3": 1e10}
SENSOR_SETS = {
    "a,x": ("acceleration", "displacement"),
    "x": ("displacement",),
    "a": ("acceleration",),
    "a,v,x": ("acceleration", "velocity", "displacement"),
}
SEED = 20240611


def _rms(values) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


def accuracy() -> dict:
    f0 = np.sqrt(PARAMETERS["k1"] / MASS) / (2 * np.pi)
    excitation = modulated_sine(f0 / 6, 10.0, 20, 100 * f0 / 6)
    sim = simulate(PARAMETERS, MASS, excitation.force, excitation.sample_rate)
    rows = {}
    for label, roles in SENSOR_SETS.items():
        noise = {role: 0.01 for role in roles}
        bias = {"acceleration": 0.01} if "acceleration" in roles else None
        recording = measure(
            sim, roles=("force", *roles), noise=noise, bias=bias, rng=np.random.default_rng(SEED)
        )
        estimates = {"smoother": estimate_states(recording, "smoother")}
        if "acceleration" in roles and "displacement" in roles:
            estimates["observer"] = estimate_states(recording, "observer")
        trim = max(s.settle_samples for s in estimates.values())
        keep = slice(trim, sim.force.size - trim)
        rows[label] = {
            name: {
                "velocity": _rms(s.velocity[keep] - sim.velocity[keep]) / _rms(sim.velocity),
                "acceleration": _rms(s.acceleration[keep] - sim.acceleration[keep])
                / _rms(sim.acceleration),
                "settle_samples": s.settle_samples,
            }
            for name, s in estimates.items()
        }
    return {"n_samples": int(sim.force.size), "sample_rate": sim.sample_rate, "sets": rows}


def _python_loop(gains, measurements) -> np.ndarray:
    """A straightforward per-sample steady-state Kalman filter + RTS smoother."""
    f, h, k, g = gains.transition, gains.observation, gains.kalman_gain, gains.smoother_gain
    y = np.vstack(measurements).T
    filtered = np.empty((y.shape[0], gains.n_states))
    state = np.zeros(gains.n_states)
    for i, sample in enumerate(y):
        predicted = f @ state
        state = predicted + k @ (sample - h @ predicted)
        filtered[i] = state
    smoothed = filtered.copy()
    for i in range(y.shape[0] - 2, -1, -1):
        smoothed[i] = filtered[i] + g @ (smoothed[i + 1] - f @ filtered[i])
    return smoothed


def throughput(n_samples: int = 10_000_000, n_loop: int = 100_000) -> dict:
    sample_rate = 10_000.0
    rng = np.random.default_rng(SEED)
    time_axis = np.arange(n_samples) / sample_rate
    omega = 2 * np.pi * 20.0
    displacement = 1e-3 * np.sin(omega * time_axis) + 1e-5 * rng.standard_normal(n_samples)
    acceleration = (
        -1e-3 * omega**2 * np.sin(omega * time_axis) + 0.16 + 0.16 * rng.standard_normal(n_samples)
    )
    gains = smoother_gains(
        sample_rate, {"displacement": 1e-5, "acceleration": 0.16}, 1e3, bias_frequency=1.0
    )
    run_smoother(gains, displacement=displacement[:100_000], acceleration=acceleration[:100_000])
    best, cpu, load = np.inf, np.inf, []
    for _ in range(3):
        load.append(os.getloadavg()[0])
        start, start_cpu = time.perf_counter(), time.process_time()
        run_smoother(gains, displacement=displacement, acceleration=acceleration)
        best = min(best, time.perf_counter() - start)
        cpu = min(cpu, time.process_time() - start_cpu)
    start = time.perf_counter()
    fast = run_smoother(
        gains, displacement=displacement[:n_loop], acceleration=acceleration[:n_loop]
    )
    fast_small = time.perf_counter() - start
    start = time.perf_counter()
    slow = _python_loop(gains, [displacement[:n_loop], acceleration[:n_loop]])
    loop = time.perf_counter() - start
    middle = slice(n_loop // 4, -n_loop // 4)
    agreement = float(
        np.max(np.abs(slow[middle, 1] - fast["velocity"][middle])) / _rms(fast["velocity"])
    )
    return {
        "n_samples": n_samples,
        "seconds": best,
        "cpu_seconds": cpu,
        "load_average": max(load),
        "samples_per_second": n_samples / best,
        "loop_samples": n_loop,
        "loop_seconds": loop,
        "smoother_seconds_same": fast_small,
        "speedup_per_sample": (loop / n_loop) / (best / n_samples),
        "loop_velocity_agreement": agreement,
    }


def main() -> dict:
    results = {"accuracy": accuracy(), "throughput": throughput()}
    acc = results["accuracy"]
    print(
        f"velocity / acceleration RMS error relative to RMS ({acc['n_samples']} samples at "
        f"{acc['sample_rate']:.4g} Hz, 1 % noise, 1 % accelerometer bias)"
    )
    print(
        f"{'sensors':<8} {'observer v':>11} {'smoother v':>11} {'observer a':>11} "
        f"{'smoother a':>11}"
    )
    for label, row in acc["sets"].items():

        def cell(name, key, row=row):
            return f"{100 * row[name][key]:10.3f}%" if name in row else f"{'n/a':>11}"

        print(
            f"{label:<8} {cell('observer', 'velocity')} {cell('smoother', 'velocity')} "
            f"{cell('observer', 'acceleration')} {cell('smoother', 'acceleration')}"
        )
    ax = acc["sets"]["a,x"]
    ratio = ax["observer"]["velocity"] / ax["smoother"]["velocity"]
    print(
        f"{{a,x}} velocity error: observer / smoother = {ratio:.2f} (floor 2), smoother "
        f"{100 * ax['smoother']['velocity']:.3f} % (floor 1 %)"
    )
    tp = results["throughput"]
    print(
        f"throughput (one thread): {tp['n_samples']:.3g} samples of {{a,x}} in "
        f"{tp['seconds']:.3f} s "
        f"wall, {tp['cpu_seconds']:.3f} s CPU ({tp['samples_per_second']:.3g} samples/s; target "
        f"< 1.5 s; load average {tp['load_average']:.1f} on {os.cpu_count()} cores)"
    )
    print(
        f"per-sample Python Kalman smoother on {tp['loop_samples']} samples: "
        f"{tp['loop_seconds']:.2f} s; IIR smoother {tp['speedup_per_sample']:.0f}x faster per "
        f"sample (agreement {tp['loop_velocity_agreement']:.1e} of RMS velocity)"
    )
    results["velocity_ratio_a_x"] = ratio
    out = Path(__file__).resolve().parent / "results"
    out.mkdir(exist_ok=True)
    (out / "estimators.json").write_text(json.dumps(results, indent=2))
    return results


if __name__ == "__main__":
    main()
