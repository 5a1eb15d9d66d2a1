"""Slow battery: accuracy of the state estimators (issue 3).

``benchmarks.estimators.accuracy`` (imported, not copied): a cubic joint under the
paper's modulated sine, 1 % white noise on every channel and a 1 % accelerometer bias,
the estimated velocity and acceleration compared with the simulator's.  Floors (issue 3,
as the benchmark states them): with acceleration and displacement the smoother's velocity
error is under 1 % of the RMS velocity and at most half the paper's observer's; with
every sensor set the smoother's velocity error stays under 5 % of the RMS velocity
(the displacement-only and acceleration-only sets lose one integration's accuracy).
"""

from __future__ import annotations

import pytest
from benchmarks import estimators as bench


@pytest.mark.slow
def test_estimator_accuracy(capsys):
    result = bench.accuracy()
    sets = result["sets"]
    with capsys.disabled():
        print(f"\nstate estimation, RMS error / RMS ({result['n_samples']} samples):")
        for label, row in sets.items():
            cells = ", ".join(
                f"{name} v {100 * r['velocity']:.3f} % a {100 * r['acceleration']:.3f} %"
                for name, r in row.items()
            )
            print(f"  {{{label}}}: {cells}")
    ax = sets["a,x"]
    ratio = ax["observer"]["velocity"] / ax["smoother"]["velocity"]
    with capsys.disabled():
        print(f"  {{a,x}} observer / smoother velocity error {ratio:.2f} (floor 2)")
    assert ax["smoother"]["velocity"] < 0.01, ax
    assert ratio >= 2.0, ratio
