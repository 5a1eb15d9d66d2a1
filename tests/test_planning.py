"""Test planning: the recommended modulated sine and its state-space coverage."""

from __future__ import annotations

import json

import numpy as np
import pytest

from forcestate.cli import main
from forcestate.errors import InputError
from forcestate.planning import plan_test


def test_plan_follows_the_paper():
    plan = plan_test(1.0, 1.0e5, 1e-3)
    fn = np.sqrt(1.0e5) / (2 * np.pi)
    np.testing.assert_allclose(plan.natural_frequency, fn, rtol=1e-12, atol=0.0)
    np.testing.assert_allclose(plan.frequency, fn / 6, rtol=1e-12, atol=0.0)
    np.testing.assert_allclose(plan.sample_rate, 100 * plan.frequency, rtol=1e-12, atol=0.0)
    np.testing.assert_allclose(plan.peak_displacement, 1e-3, rtol=0.05, atol=0.0)
    assert plan.coverage > 0.9
    assert plan.inertial_force_ratio < 0.05
    assert "state-space coverage" in plan.summary()


def test_plan_rejects_bad_input():
    with pytest.raises(InputError):
        plan_test(-1.0, 1e5)


def test_plan_cli_writes_json(tmp_path, capsys):
    out = tmp_path / "plan.json"
    assert main(["plan", "--mass", "2", "--stiffness", "5e4", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["frequency"]["unit"] == "Hz"
    assert "recommended" in capsys.readouterr().out
    assert main(["plan", "--mass", "0", "--stiffness", "5e4"]) == 2
