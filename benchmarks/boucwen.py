"""Bouc-Wen benchmark: identify from the sine sweep, validate on the multisine.

Identify m, c, k, alpha and the identifiable products beta*gamma, beta*delta (nu = 1)
from the sine-sweep record (force and displacement only, fs = 750 Hz, from rest):
states by 8th-order central differences of the displacement (the data are noise
free), an equation-error fit with the memory state integrated from the estimated
velocity, then a simulation-error refinement against the displacement.  The
identified model is simulated on the periodic multisine validation input (four
periods from rest, the last one compared, the force interpolated band-limited) and
its RMS simulation error is printed beside the published ones.

Run: ``.venv/bin/python benchmarks/boucwen.py [--data PATH] [--no-refine]``.
Writes ``benchmarks/results/boucwen.json``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from forcestate.errors import InputError
from forcestate.io import write_json
from forcestate.memory.hysteresis import (
    BoucWenParameters,
    identify_boucwen,
    periodic_dense_force,
    simulate_boucwen,
)

HERE = Path(__file__).resolve().parent
DEFAULT_DATA = HERE.parent / ".." / "shared" / "data" / "boucwen"
SAMPLE_RATE = 750.0
PUBLISHED_RMS_M = {"PNLSS": 1.87e-5, "dynoNet": 4.52e-5, "NFIR": 1.63e-4}
FLOOR_M = 1.87e-5
AIM_M = 1e-6
TRUE = BoucWenParameters.from_classic(2.0, 10.0, 5e4, 5e4, 1e3, 0.8, -1.1)
VALIDATION_PERIODS = 4
VALIDATION_SUBSTEPS = 8


def load_signal(folder: Path, name: str) -> np.ndarray:
    """One benchmark signal as a 1-D float array."""
    from scipy.io import loadmat

    path = folder / f"{name}.mat"
    if not path.is_file():
        raise InputError(f"benchmark file {path} is absent")
    return np.asarray(loadmat(path)[name], dtype=float).ravel()


def multisine_error(parameters: BoucWenParameters, force, displacement) -> float:
    """RMS error [m] of the steady-state response over the last of several periods."""
    dense = periodic_dense_force(force, VALIDATION_SUBSTEPS, VALIDATION_PERIODS)
    sim = simulate_boucwen(
        parameters,
        np.tile(force, VALIDATION_PERIODS),
        SAMPLE_RATE,
        substeps=VALIDATION_SUBSTEPS,
        dense_force=dense,
    )
    last = sim.displacement[-force.size :]
    return float(np.sqrt(np.mean((last - displacement) ** 2)))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--no-refine", action="store_true")
    args = parser.parse_args(argv)
    if not args.data.is_dir():
        print(f"skipped: Bouc-Wen data folder {args.data} is absent")
        return 0
    u_sweep = load_signal(args.data, "uval_sinesweep")
    y_sweep = load_signal(args.data, "yval_sinesweep")
    u_ms = load_signal(args.data, "uval_multisine")
    y_ms = load_signal(args.data, "yval_multisine")
    start = time.perf_counter()
    fit = identify_boucwen(u_sweep, y_sweep, SAMPLE_RATE, refine=not args.no_refine)
    seconds = time.perf_counter() - start
    rows = {
        "identified (adopted)": fit.parameters,
        "equation error only": fit.equation_error_parameters,
        "true parameters (reference)": TRUE,
    }
    errors = {name: multisine_error(p, u_ms, y_ms) for name, p in rows.items()}
    print(fit.summary())
    print(f"identification time {seconds:.1f} s\n")
    print(
        "true:",
        ", ".join(
            f"{n}={getattr(TRUE, n):.6g}"
            for n in ("m", "c", "k", "alpha", "beta_gamma", "beta_delta")
        ),
    )
    print(f"\n{'model':<30} {'multisine RMS [m]':>18}")
    for name, value in errors.items():
        print(f"{name:<30} {value:18.3e}")
    for name, value in PUBLISHED_RMS_M.items():
        print(f"{'published ' + name:<30} {value:18.3e}")
    adopted = errors["identified (adopted)"]
    verdict = "PASS" if adopted < FLOOR_M else "FAIL"
    print(
        f"\nfloor {FLOOR_M:.3g} m: {verdict}; aim {AIM_M:.0e} m: "
        f"{'met' if adopted < AIM_M else 'not met'}"
    )
    out = HERE / "results"
    out.mkdir(exist_ok=True)
    write_json(
        out / "boucwen.json",
        {
            "fit": fit.to_dict(),
            "multisine_rms_m": errors,
            "published_rms_m": PUBLISHED_RMS_M,
            "floor_m": FLOOR_M,
            "pass": adopted < FLOOR_M,
            "identification_seconds": seconds,
        },
    )
    return 0 if adopted < FLOOR_M else 1


if __name__ == "__main__":
    sys.exit(main())
