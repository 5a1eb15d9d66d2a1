"""CPU seconds of the numpy passes against the numba kernels they replaced (tests/numba_references).

    .venv/bin/python benchmarks/numpy_kernels.py --sizes 1e6,1e7

Per group (record checks, map, Gram pass, five-tap restoration), the best of ``--repeat``
runs of process time, after a warm-up call (numba's compile or cache load not counted).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import numba_references as old
from forcestate import map_kernels as new_map
from forcestate.fit import gram
from forcestate.fit.restore_kernel import five_taps
from forcestate.fit.uncertainty import batch_bounds
from forcestate.io import validate_kernels as new_checks
from forcestate.threads import single_threaded_blas


def _best(job, repeat: int) -> float:
    job()
    times = []
    for _ in range(repeat):
        start = time.process_time()
        job()
        times.append(time.process_time() - start)
    return min(times)


def _checks(kernels, t, x):
    kernels.time_steps(t, 1e-3)
    kernels.worst_deviation(t, 1e-3, 0.0)
    kernels.rail_samples(x, -0.999, 0.999)
    mean = float(np.mean(x))
    level = 0.1 * np.sqrt(kernels.centred_squares(x, mean) / x.size)
    kernels.sign_changes(x, mean, level)


def _map(kernels, x, v, f, mask):
    lo_x, hi_x, lo_v, hi_v, _ = kernels.masked_range(x, v, mask)
    x_edges, v_edges = np.linspace(lo_x, hi_x, 26), np.linspace(lo_v, hi_v, 26)
    sums = np.zeros(625, np.int64), np.zeros(625), np.zeros(625)
    kernels.cell_sums(x, v, f, mask, x_edges, True, v_edges, True, *sums)
    kernels.cells(x, v, x_edges, True, v_edges, True, np.empty(x.size, np.int64))
    kernels.masked_squares(f, mask)


def _old_pass(columns, target, used, extra, start, mean, bounds, size):
    grams = np.zeros((bounds.size - 1, start.size + 3, start.size + 3))
    for lo in range(0, used.size, size):
        hi = min(lo + size, used.size)
        old._accumulate(
            np.ascontiguousarray(columns(lo, hi)),
            target[lo:hi],
            extra[lo:hi],
            used[lo:hi],
            start,
            mean,
            lo,
            bounds,
            grams,
        )


def _rows(n: int, rng) -> dict:
    """The (numba, numpy) jobs of each kernel group on records of ``n`` samples."""
    t = np.arange(n) / 1000.0 + 1e-8 * rng.standard_normal(n)
    x = np.sin(np.arange(n) * 0.013) + 0.01 * rng.standard_normal(n)
    v = np.cos(np.arange(n) * 0.013) + 0.01 * rng.standard_normal(n)
    f = 3.0 * x + v + 0.1 * rng.standard_normal(n)
    mask = rng.random(n) < 0.99
    design = np.column_stack([x, v, x**3, np.sign(v)])
    start, used = np.array([3.0, 1.0, 0.0, 0.0]), mask
    bounds = batch_bounds(n, int(used.sum()))

    def columns(lo, hi, design=design):
        return design[lo:hi]

    args_pass = (columns, f, used, x, start, 0.0, bounds, gram.CHUNK)
    taps, ends = np.array([0.01, -0.04, 1.06, -0.04, 0.01]), np.zeros(2)
    out = np.empty(n)
    return {
        "record checks": (
            lambda: _checks(old, t, x),
            lambda: _checks(new_checks, t, x),
        ),
        "map (range, sums, cells, squares)": (
            lambda: _map(old, x, v, f, mask),
            lambda: _map(new_map, x, v, f, mask),
        ),
        "Gram pass (4 terms + a)": (
            lambda: _old_pass(*args_pass),
            lambda: gram._pass(*args_pass),
        ),
        "five taps (one channel)": (
            lambda: old.five_taps(x, taps, ends, ends, out),
            lambda: five_taps(x, taps, ends, ends, out),
        ),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sizes", default="1e6,1e7")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)
    with single_threaded_blas():  # as identify runs
        _report(args, rng)
    return 0


def _report(args, rng) -> None:
    for n in (int(float(s)) for s in args.sizes.split(",")):
        rows = _rows(n, rng)
        for name, (numba_job, numpy_job) in rows.items():
            before, after = _best(numba_job, args.repeat), _best(numpy_job, args.repeat)
            print(f"n={n:.0e} {name:36s} numba {before:7.3f} s  numpy {after:7.3f} s")


if __name__ == "__main__":
    raise SystemExit(main())
