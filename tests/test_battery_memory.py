"""Slow battery: memory detection over 20 seeds each (issue 7).

The records of ``benchmarks/memory_detection.py`` (imported from it: three modulated-sine
tests at 0.2, 2 and 20 Hz, 0.4 % noise on every channel, M = 1 kg):

- a linear-memory joint (k1, b1, kappa, p): right when memory is detected, of kind
  "linear", with kappa and p within 5 %;
- the same spring-damper without memory: right when no memory is reported and the
  frequency homogeneity test of (k_eff, b_eff) is not significant;
- the same without memory and the mass fitted jointly: right when no memory is reported
  and the mass is within 3 of its standard errors of 1 kg.

Floor (the benchmark's, issue 7): 19/20 right in each battery.
"""

from __future__ import annotations

import numpy as np
import pytest
from benchmarks import memory_detection as bench

from forcestate.memory import analyse_memory

SEEDS = 20
FLOOR = 19
MEMORY = {"k1": bench.K1, "b1": bench.B1, "kappa": bench.KAPPA, "p": bench.P}
PLAIN = {"k1": bench.K1, "b1": bench.B1}


def _print(capsys, lines):
    with capsys.disabled():
        print("\n" + "\n".join(lines))


@pytest.mark.slow
def test_linear_memory_is_detected_over_20_seeds(capsys):
    right, kappa_err, p_err = 0, [], []
    for seed in range(SEEDS):
        result = analyse_memory(
            bench.test_records(MEMORY, seed), mass=bench.MASS, estimator="observer"
        )
        model = result.linear_memory
        if model is None:
            continue
        kappa_err.append(abs(model.kappa / bench.KAPPA - 1))
        p_err.append(abs(model.p / bench.P - 1))
        right += bool(
            result.memory_detected
            and result.kind == "linear"
            and kappa_err[-1] < 0.05
            and p_err[-1] < 0.05
        )
    _print(
        capsys,
        [
            f"linear memory detected, kappa and p within 5 %: {right}/{SEEDS} (floor {FLOOR})",
            f"  largest error: kappa {100 * max(kappa_err, default=np.nan):.2f} %, "
            f"p {100 * max(p_err, default=np.nan):.2f} %",
        ],
    )
    assert right >= FLOOR, right


@pytest.mark.slow
def test_no_memory_is_reported_for_a_spring_damper_over_20_seeds(capsys):
    plain_right, fit_right, masses, z, p_values = 0, 0, [], [], []
    for seed in range(SEEDS):
        records = bench.test_records(PLAIN, seed + 1000)
        plain = analyse_memory(records, mass=bench.MASS, estimator="observer")
        p_values.append(plain.frequency_test.p_value)
        plain_right += bool(not plain.memory_detected and not plain.frequency_test.significant)
        fitted = analyse_memory(records)
        joint = fitted.joint_mass
        masses.append(joint.mass)
        z.append((joint.mass - bench.MASS) / joint.stderr)
        fit_right += bool(not fitted.memory_detected and abs(z[-1]) < 3.0)
    _print(
        capsys,
        [
            f"no memory, mass known, k_eff/b_eff consistent: {plain_right}/{SEEDS} "
            f"(floor {FLOOR}); frequency-test p-values: median {np.median(p_values):.2f}, "
            f"fraction < 0.05 {np.mean(np.array(p_values) < 0.05):.2f}",
            f"no memory, mass fitted, within 3 stderr of 1 kg: {fit_right}/{SEEDS} "
            f"(floor {FLOOR}); mass mean {np.mean(masses):.4f} kg, spread "
            f"{np.std(masses):.4f} kg, rms (M - 1)/stderr {np.sqrt(np.mean(np.square(z))):.2f}",
        ],
    )
    assert plain_right >= FLOOR, plain_right
    assert fit_right >= FLOOR, fit_right
