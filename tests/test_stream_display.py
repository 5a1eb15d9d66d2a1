"""The figures and the report of a streamed identification (forcestate.stream.display)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from forcestate.pipeline import identify
from forcestate.stream import ArraySource, identify_stream
from forcestate.stream.display import display_plan, display_sample, displayed

TERMS = "k1,b1,k3,f_f"
RTOL = 1e-9  # the streamed engine equals the in-memory pipeline to this (tests/test_stream.py)
MAX_POINTS = 1000  # 3001 samples: one in 5 kept (the least prime >= 4)


def _streamed(recording, estimator, fit_mass, terms=TERMS, **extra):
    options = {
        "mass": None if fit_mass else 0.9,
        "fit_mass": fit_mass,
        "terms": terms,
        "estimator": estimator,
        "chunk_size": 700,
        **extra,
    }
    source = ArraySource.of_recording(recording)
    result = identify_stream(source, **options, cache_bytes=0)
    return source, result, display_plan(source, result, options)


def _close(got, want, what):
    """Arrays crossing zero: RTOL relative to the quantity's largest magnitude."""
    scale = float(np.max(np.abs(want)))
    np.testing.assert_allclose(got, want, rtol=RTOL, atol=RTOL * scale, err_msg=what)


@pytest.mark.parametrize("estimator", ["observer", "smoother"])
@pytest.mark.parametrize("fit_mass", [False, True])
def test_sample_equals_the_in_memory_states_at_its_samples(stream_recording, estimator, fit_mass):
    from forcestate.plots import display_map, residual_map

    rec = stream_recording
    source, result, plan = _streamed(rec, estimator, fit_mass)
    reference = identify(
        rec, mass=None if fit_mass else 0.9, fit_mass=fit_mass, terms=TERMS, estimator=estimator
    )
    sample = display_sample(source, plan, result, max_points=MAX_POINTS)
    at = sample.positions
    assert sample.every == 5 and at.size <= MAX_POINTS
    np.testing.assert_array_equal(at, np.arange(0, rec.n_samples, 5), err_msg="positions")
    states = reference.states
    _close(sample.displacement, states.displacement[at], f"{estimator}: x [m]")
    _close(sample.velocity, states.velocity[at], f"{estimator}: x' [m/s]")
    _close(sample.acceleration, states.acceleration[at], f"{estimator}: x'' [m/s^2]")
    _close(sample.transmitted_force, reference.transmitted_force[at], f"{estimator}: F_T [N]")
    np.testing.assert_array_equal(sample.used, reference.used[at], err_msg="the fit's mask")
    np.testing.assert_array_equal(sample.settled, states.valid_mask()[at], err_msg="settled")
    np.testing.assert_array_equal(sample.measured["force"], rec.force[at], err_msg="F [N]")
    # the maps of the figures are binned over every sample, as in memory
    shown = displayed(result, sample)
    for name, got, want in (
        ("display map", display_map(shown), display_map(reference)),
        ("residual map", residual_map(shown), residual_map(reference)),
    ):
        np.testing.assert_array_equal(got.count, want.count, err_msg=f"{name}: count")
        scale = float(np.max(np.abs(want.total)))
        np.testing.assert_allclose(
            got.total, want.total, rtol=RTOL, atol=RTOL * scale, err_msg=f"{name}: sum F_T [N]"
        )


def test_display_identification_draws_every_figure_and_says_it_is_sampled(stream_recording):
    from forcestate.plots import identification_figures
    from forcestate.report import render_report

    source, result, plan = _streamed(stream_recording, "observer", False)
    sample = display_sample(source, plan, result, max_points=MAX_POINTS)
    shown = displayed(result, sample, start_time=2.5)
    assert shown.recording.sample_rate == pytest.approx(stream_recording.sample_rate / 5, rel=1e-15)
    np.testing.assert_allclose(
        shown.recording.time[:3], 2.5 + np.array([0, 5, 10]) / stream_recording.sample_rate,
        rtol=1e-15, atol=0, err_msg="time [s] of the sample",
    )  # fmt: skip
    figures = identification_figures(shown)
    for stem in ("time_histories", "reconstruction"):
        assert "One sample in 5 of the record's 3001" in figures[stem][0], stem
    assert "every sample of the record" in figures["map_surface"][0]
    html = render_report(identification=result, display=shown, interactive=False)
    assert "one sample in 5" in html
    assert '<td>samples</td><td class="num">3001</td>' in html  # the record's, not the sample's
    assert "k3" in html and "Parameters" in html


@pytest.mark.parametrize("n", [16, 3001, 200_000, 200_001, 10_000_000, 123_456_789])
def test_sample_step_is_a_prime_that_keeps_at_most_max_points(n):
    from forcestate.stream.display import DEFAULT_MAX_POINTS, sample_step

    k = sample_step(n, DEFAULT_MAX_POINTS)
    assert -(-n // k) <= DEFAULT_MAX_POINTS
    if n <= DEFAULT_MAX_POINTS:
        assert k == 1
    else:
        assert k >= -(-n // DEFAULT_MAX_POINTS)
        assert all(k % d for d in range(2, k)), k


def test_sample_step_visits_every_phase_of_a_whole_sample_period():
    """A 10 Hz sine at 1 kHz (100 samples a period), 1e7 samples: k = 50 would keep two
    phases; the prime k keeps all 100."""
    from forcestate.stream.display import DEFAULT_MAX_POINTS, sample_step

    k = sample_step(10_000_000, DEFAULT_MAX_POINTS)
    assert np.unique(np.arange(0, 10_000_000, k) % 100).size == 100


def _write_h5(path, rec):
    h5py = pytest.importorskip("h5py")
    with h5py.File(path, "w") as handle:
        handle.attrs["sample_rate"] = rec.sample_rate
        for role in ("force", "acceleration", "displacement"):
            handle.create_dataset(role, data=getattr(rec, role))


def _leaves(document, path=""):
    """(path, value) of every numeric leaf of a JSON document."""
    if isinstance(document, dict):
        for key, value in document.items():
            yield from _leaves(value, f"{path}.{key}")
    elif isinstance(document, list):
        for k, value in enumerate(document):
            yield from _leaves(value, f"{path}[{k}]")
    elif isinstance(document, (int, float)) and not isinstance(document, bool):
        yield path, document


# ~20 s each (two figure sets); the smoother's in make test-all (slow): its display
# sample is checked against the in-memory states above in make test
@pytest.mark.parametrize(
    "estimator", ["observer", pytest.param("smoother", marks=pytest.mark.slow)]
)
def test_streamed_cli_writes_the_in_memory_figures_and_report(
    stream_recording, tmp_path, estimator
):
    from forcestate.cli import main

    data = tmp_path / "record.h5"
    _write_h5(data, stream_recording)
    base = ["identify", str(data), "--mass", "0.9", "--terms", TERMS, "--quiet"]
    base += ["--estimator", estimator]
    assert main([*base, "--plots", str(tmp_path / "memory")]) == 0
    streamed = [*base, "--chunk-size", "700"]
    assert main([*streamed, "--json", str(tmp_path / "plain.json")]) == 0
    outputs = ["--plots", str(tmp_path / "stream"), "--report", str(tmp_path / "r.html")]
    assert main([*streamed, "--json", str(tmp_path / "figs.json"), *outputs]) == 0
    in_memory = sorted(p.name for p in (tmp_path / "memory").iterdir())
    assert in_memory and sorted(p.name for p in (tmp_path / "stream").iterdir()) == in_memory
    html = (tmp_path / "r.html").read_text()
    plain = json.loads((tmp_path / "plain.json").read_text())
    for name in TERMS.split(","):
        assert f"<td>{name}</td>" in html, name
    assert "Parameters" in html and "Fit statistics" in html
    # asking for figures changes no number of the JSON
    with_figures = json.loads((tmp_path / "figs.json").read_text())
    got, want = dict(_leaves(with_figures)), dict(_leaves(plain))
    assert got.keys() == want.keys()
    for path, value in want.items():
        assert got[path] == value, path


def test_streamed_auto_terms_write_figures(stream_recording, tmp_path):
    from forcestate.cli import main

    data = tmp_path / "record.h5"
    _write_h5(data, stream_recording)
    shape = ["--shape", "x_db=1e-4", "--shape", "v_s=0.01"]
    args = ["identify", str(data), "--mass", "0.9", "--terms", "auto", *shape, "--quiet"]
    args += ["--chunk-size", "700", "--plots", str(tmp_path / "figs")]
    args += ["--report", str(tmp_path / "r.html"), "--json", str(tmp_path / "r.json")]
    assert main(args) == 0
    chosen = json.loads((tmp_path / "r.json").read_text())["terms"]
    assert (tmp_path / "figs" / "map_surface.png").stat().st_size > 1000
    html = (tmp_path / "r.html").read_text()
    assert "Term selection" in html
    for name in chosen:
        assert f"<td>{name}</td>" in html, name


def test_dask_run_draws_its_figures_from_a_pass_in_order(stream_recording, tmp_path):
    """--dask: the chunks on Dask, then the display pass here on the same source; its
    figures equal the chunked run's (the same states, the same result)."""
    pytest.importorskip("distributed")
    from forcestate.cli import main

    data = tmp_path / "record.h5"
    _write_h5(data, stream_recording)
    base = ["identify", str(data), "--mass", "0.9", "--terms", TERMS, "--quiet"]
    base += ["--estimator", "observer", "--chunk-size", "700"]
    assert main([*base, "--plots", str(tmp_path / "chunked")]) == 0
    assert main([*base, "--dask", "--plots", str(tmp_path / "dask")]) == 0
    stems = sorted(p.name for p in (tmp_path / "chunked").iterdir())
    assert stems and sorted(p.name for p in (tmp_path / "dask").iterdir()) == stems
    figure = "time_histories.png"  # drawn from the states alone: byte for byte the same
    assert (tmp_path / "dask" / figure).read_bytes() == (tmp_path / "chunked" / figure).read_bytes()
