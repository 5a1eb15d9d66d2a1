"""``identify --refine simulation --report``: the report carries the refinement the JSON's
top-level parameters come from (before, only the equation-error fit was in the report)."""

from __future__ import annotations

import json

import numpy as np


def test_the_report_shows_the_refined_fit(tmp_path):
    from forcestate.cli import main
    from forcestate.excitation import modulated_sine
    from forcestate.simulate import measure, simulate

    ex = modulated_sine(10.0, 100.0, 30, 1000.0)
    sim = simulate({"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10}, 0.9, ex.force, ex.sample_rate)
    noise = {"force": 0.01, "acceleration": 0.01, "displacement": 0.01}
    rec = measure(sim, noise=noise, rng=np.random.default_rng(2))
    data = tmp_path / "rec.npz"
    np.savez(
        data,
        time=rec.time,
        force=rec.force,
        acceleration=rec.acceleration,
        displacement=rec.displacement,
    )
    report, out = tmp_path / "r.html", tmp_path / "r.json"
    args = ["identify", str(data), "--mass", "0.9", "--terms", "k1,b1,k3", "--quiet"]
    args += ["--refine", "simulation", "--report", str(report), "--json", str(out)]
    assert main(args) == 0
    html, saved = report.read_text(), json.loads(out.read_text())
    assert "Refinement by simulation error (--refine simulation)" in html
    assert "RMS free-run displacement error" in html
    for name in ("k1", "b1", "k3"):
        refined = saved["parameters"][name]["value"]
        assert f"{refined:.6g}" in html, f"{name}: the refined value {refined:.6g} is reported"
