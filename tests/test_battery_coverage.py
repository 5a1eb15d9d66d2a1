"""Slow battery: calibration of the 95 % intervals of k1 and b1 over 60 seeds (issue 4).

The setting of ``benchmarks/interval_coverage.py`` (its default row): a cubic joint
(k1, b1, k3; M = 0.9 kg), modulated sine 10 Hz, 100 N, 60 cycles at 2 kHz, 1 % white
noise on force, acceleration and displacement, fitted with the true terms and the known
mass with the default options (smoother, batch-means intervals, gain restored).
Floor (the benchmark's and issue 4's): coverage of k1 and b1 within 90-99 %.
"""

from __future__ import annotations

import numpy as np
import pytest

from forcestate.excitation import modulated_sine
from forcestate.pipeline import identify
from forcestate.simulate import measure, simulate

TRUTH = {"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10}
MASS = 0.9
NOISE = 0.01
SEEDS = 60
FLOOR = (0.90, 0.99)


@pytest.mark.slow
def test_interval_coverage_over_60_seeds(capsys):
    excitation = modulated_sine(10.0, 100.0, 60, 2000.0)
    sim = simulate(TRUTH, MASS, excitation.force, excitation.sample_rate)
    inside = {name: [] for name in TRUTH}
    z = {name: [] for name in TRUTH}
    for seed in range(SEEDS):
        recording = measure(
            sim,
            noise={"force": NOISE, "acceleration": NOISE, "displacement": NOISE},
            rng=np.random.default_rng(seed),
        )
        result = identify(recording, mass=MASS, terms=tuple(TRUTH))
        for name, truth in TRUTH.items():
            p = result.parameters[name]
            inside[name].append(p.ci95[0] <= truth <= p.ci95[1])
            z[name].append((p.value - truth) / p.stderr)
    coverage = {name: float(np.mean(values)) for name, values in inside.items()}
    with capsys.disabled():
        print(f"\n95 % interval coverage over {SEEDS} seeds (1 % noise, default options):")
        for name in TRUTH:
            print(
                f"  {name}: {100 * coverage[name]:.1f} % (mean z {np.mean(z[name]):+.2f}, "
                f"sd z {np.std(z[name]):.2f})" + (" (info)" if name == "k3" else "")
            )
        print(f"  floor {100 * FLOOR[0]:.0f}-{100 * FLOOR[1]:.0f} % for k1 and b1")
    for name in ("k1", "b1"):
        assert FLOOR[0] <= coverage[name] <= FLOOR[1], (name, coverage[name])
