"""The memory verdict needs a difference both statistically and practically significant.

On clean records the HAC errors of the planes are nearly zero, and estimation or rounding
error alone made a spring-damper 'linear' (chi^2 4.1e6 on 4 dof noise-free); the
equivalence margin (a fraction of the dynamic stiffness |k_eff + i omega b_eff|) keeps it
'none' while real memory and hysteresis, tens of percent of it, are still found.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from tests.test_memory import PLAIN, bouc_wen_records, records

from forcestate.cli import main
from forcestate.errors import InputError
from forcestate.memory import analyse_memory
from forcestate.memory.stats import chi2_test, relative_plane_difference

LINEAR_MEMORY = {"k1": 1e5, "b1": 5.0, "kappa": 2e4, "p": 2.0 * np.pi}


def noise_free(parameters, frequencies=(0.2, 2.0, 20.0)):
    """Noise-free modulated-sine records, 100 samples a cycle (``simulate``'s default)."""
    from forcestate.excitation import modulated_sine
    from forcestate.simulate import measure, simulate

    out = []
    for f in frequencies:
        ex = modulated_sine(f, 100.0, 20, 100.0 * f)
        out.append(measure(simulate(parameters, 1.0, ex.force, ex.sample_rate)))
    return out


@pytest.fixture(scope="module")
def clean_plain():
    return noise_free(PLAIN)


def test_chi2_test_counts_only_differences_beyond_the_margin():
    small = chi2_test("frequency", 1e6, 4, 0.01, effect=1e-4, margin=0.01)
    assert small.statistically_significant and not small.significant and small.below_margin
    assert "within the 1 % margin" in small.verdict()
    large = chi2_test("frequency", 1e6, 4, 0.01, effect=0.05, margin=0.01)
    assert large.significant and not large.below_margin and large.verdict() == "significant"
    # a large effect with a chi^2 in its errors is not significant either
    assert not chi2_test("frequency", 1.0, 4, 0.01, effect=0.5, margin=0.01).significant
    # no effect, or a NaN one, leaves the chi^2 alone to decide
    assert chi2_test("frequency", 1e6, 4, 0.01).significant
    assert chi2_test("frequency", 1e6, 4, 0.01, effect=float("nan"), margin=0.01).significant
    document = small.to_dict()
    assert document["significant"] is False and document["statistically_significant"] is True
    assert document["relative_difference"] == 1e-4 and document["margin"] == 0.01


def test_relative_plane_difference_is_a_fraction_of_the_dynamic_stiffness():
    # db = 1 N s/m at omega = 100 rad/s on |K*| = |1e4 + 1e3 i|: 100 / 10049.9
    frequency = 100.0 / (2.0 * np.pi)
    value = relative_plane_difference([[1e4, 10.0]], [1e4, 9.0], [frequency])
    np.testing.assert_allclose(value, 100.0 / np.hypot(1e4, 1e3), rtol=1e-12, err_msg="db only")
    value = relative_plane_difference([[1e4, 0.0], [2e4, 0.0]], [[1e4, 0.0], [1.9e4, 0.0]], [1, 2])
    np.testing.assert_allclose(value, 0.05, rtol=1e-12, err_msg="the largest over tests")


def test_noise_free_spring_damper_has_no_memory(clean_plain):
    """N2: noise-free k1 1e5, b1 5 at 0.2, 2, 20 Hz was 'linear' (kappa -44 N/m)."""
    result = analyse_memory(clean_plain, mass=1.0)
    assert result.kind == "none" and not result.memory_detected, result.summary()
    b_eff = [t.b_eff for t in result.tests]
    np.testing.assert_allclose(b_eff, 5.0, rtol=1e-4, err_msg="smoother planes, noise-free")
    freq = result.frequency_test
    assert freq.statistically_significant and freq.effect < 1e-5, result.summary()
    summary = result.summary()
    assert "within the 1 % margin: not significant" in summary, summary
    assert "differences within 0.01 count as none" in summary, summary
    assert "nan +- nan" not in summary and "not estimated (< 200 samples)" in summary, summary
    assert result.to_dict()["options"]["margin"] == 0.01
    # the chi-square tests alone (margin 0) call the estimation error memory
    assert analyse_memory(clean_plain, mass=1.0, margin=0.0).kind != "none"


@pytest.mark.parametrize("seed", [0, 1])
def test_noisy_spring_damper_has_no_memory_with_either_estimator(seed):
    """N2: 0.4 % noise at 0.2, 2, 8 Hz: the observer's b_eff was -30 N s/m at 0.2 Hz and
    the kind 'hysteretic'/'undetermined'; the smoother's 'linear' (kappa 37 N/m)."""
    recs = records(PLAIN, seed, frequencies=(0.2, 2.0, 8.0))
    default = analyse_memory(recs, mass=1.0)
    assert default.kind == "none", default.summary()
    assert {t.estimator for t in default.tests} == {"smoother"}
    observer = analyse_memory(recs, mass=1.0, estimator="observer")
    assert observer.kind == "none", observer.summary()


def test_linear_memory_is_still_linear_with_kappa_close_to_the_truth():
    recs = records(LINEAR_MEMORY, 0, frequencies=(0.2, 2.0, 8.0))
    result = analyse_memory(recs, mass=1.0)
    assert result.kind == "linear" and result.memory_detected, result.summary()
    assert result.frequency_test.effect > 0.05, result.summary()
    model = result.linear_memory
    np.testing.assert_allclose(model.kappa, 2e4, rtol=0.01, err_msg="kappa [N/m]")
    np.testing.assert_allclose(model.p, 2.0 * np.pi, rtol=0.01, err_msg="p [1/s]")
    np.testing.assert_allclose(model.k1, 1e5, rtol=1e-3, err_msg="k1 [N/m]")
    assert "memory_model" in result.to_dict()


def test_bouc_wen_at_three_frequencies_is_hysteretic_and_its_linear_fit_is_no_result():
    params, recs = bouc_wen_records([(2.0, 150.0), (5.0, 150.0), (10.0, 150.0)])
    result = analyse_memory(recs, mass=params.m)
    assert result.kind == "hysteretic", result.summary()
    summary = result.summary()
    if result.linear_memory is not None:
        assert "joint linear memory fit: not a model of this joint" in summary, summary
        assert "joint linear memory fit: k1" not in summary, summary
    assert "memory_model" not in result.to_dict()


def test_margin_is_checked_and_recorded_by_the_cli(tmp_path, clean_plain):
    with pytest.raises(InputError, match="margin"):
        analyse_memory(clean_plain, mass=1.0, margin=1.5)
    paths = []
    for i, rec in enumerate(clean_plain):
        path = tmp_path / f"t{i}.npz"
        np.savez(path, time=rec.time, **{r.value: ch.data for r, ch in rec.channels.items()})
        paths.append(str(path))
    out = tmp_path / "m.json"
    argv = ["memory", *paths, "--mass", "1", "--margin", "0", "--json", str(out), "--quiet"]
    assert main(argv) == 0
    data = json.loads(out.read_text())
    assert data["options"]["margin"] == 0.0
    frequency = data["statistics"]["frequency"]
    assert frequency["margin"] == 0.0 and frequency["statistically_significant"] is True
    assert data["kind"] != "none"
    assert main(["memory", *paths, "--mass", "1", "--margin", "1"]) == 2
