"""A fitted mass streamed (``fit_mass=True``, ``--chunk-size N --fit-mass``, ``--dask``)
equals the in-memory fit: the band filter of :func:`forcestate.fit.problem.band_filter` applied to
overlapping windows of the chunks, the normal equations of the filtered rows, one
refinement (relative 1e-9 asked; the runs below agree to about 1e-13)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from forcestate.errors import InputError
from forcestate.pipeline import identify
from forcestate.simulate import measure, simulate
from forcestate.stream import ArraySource, identify_stream, plan_identification
from forcestate.stream.massfit import BandFilter, band_of, filtered_chunks
from forcestate.terms import StateData, design_matrix

TERMS = "k1,b1,k3,f_f"
RTOL = 1e-9


def _close(got, expected, err, rtol=RTOL, atol=0.0):
    np.testing.assert_allclose(got, expected, rtol=rtol, atol=atol, err_msg=err)


def assert_same_fitted_mass(reference, streamed, err):
    """Values, intervals, fit statistics, the map and the error analysis."""
    assert not streamed.model.mass.fixed and streamed.options["fit_mass"] is True, err
    for name in ("mass", *reference.model.terms):
        ref = reference.model.mass if name == "mass" else reference.parameters[name]
        got = streamed.model.mass if name == "mass" else streamed.parameters[name]
        _close(got.value, ref.value, f"{err} {name} [SI]")
        _close(got.stderr, ref.stderr, f"{err} stderr {name} [SI]")
        _close(got.ci95, ref.ci95, f"{err} ci95 {name} [SI]")
    _close(
        streamed.uncertainty.correlation,
        reference.uncertainty.correlation,
        f"{err} correlations",
        rtol=0,
        atol=1e-9,
    )
    for field in ("rms_residual", "r2", "normalised_residual", "condition_number"):
        _close(getattr(streamed.fit, field), getattr(reference.fit, field), f"{err} {field}")
    assert (streamed.fit.n_used, streamed.fit.n_excluded) == (
        reference.fit.n_used,
        reference.fit.n_excluded,
    ), err
    fmap, ref_map = streamed.force_map, reference.force_map
    np.testing.assert_array_equal(fmap.count, ref_map.count, err_msg=f"{err} map count")
    for attr in ("total", "total_squares", "displacement_edges", "velocity_edges"):
        scale = np.max(np.abs(getattr(ref_map, attr)))
        _close(getattr(fmap, attr), getattr(ref_map, attr), f"{err} map {attr}", atol=1e-12 * scale)
    got, ref = streamed.analysis, reference.analysis
    assert got.mass_uncertainty is None and ref.mass_uncertainty is None, err
    assert got.mass_sensitivity == ref.mass_sensitivity == {}, err
    for field in ("inertial_force_ratio", "natural_frequency", "mass"):
        _close(getattr(got, field), getattr(ref, field), f"{err} {field}")


@pytest.mark.parametrize("fit_on", ["samples", "map"])
@pytest.mark.parametrize("estimator", ["observer", "smoother"])
@pytest.mark.parametrize(
    ("chunk_size", "cache_bytes"),
    [(17, 0), (333, 1 << 30), (1000, 0), (1 << 20, 0)],  # windows over up to 20 chunks
)
def test_streamed_fitted_mass_equals_in_memory(
    stream_recording, estimator, fit_on, chunk_size, cache_bytes
):
    # the defaults of both: the smoother's in-band gain restored
    reference = identify(
        stream_recording, fit_mass=True, terms=TERMS, estimator=estimator, fit_on=fit_on
    )
    streamed = identify_stream(
        ArraySource.of_recording(stream_recording),
        fit_mass=True,
        terms=TERMS,
        estimator=estimator,
        fit_on=fit_on,
        chunk_size=chunk_size,
        cache_bytes=cache_bytes,
    )
    assert_same_fitted_mass(reference, streamed, f"{estimator}/{fit_on}/{chunk_size}")


def test_streamed_fitted_mass_equals_numpy_lstsq_on_the_filtered_design(stream_recording):
    """Against a plain column-scaled lstsq on the whole record's band-filtered design
    [terms | x''] and force (the in-memory filter over samples settle:n, used rows)."""
    from forcestate.fit.problem import band_filter

    reference = identify(stream_recording, fit_mass=True, terms=TERMS, estimator="observer")
    states, used = reference.states, reference.used
    band = band_filter(stream_recording, states, used)
    columns = design_matrix(
        TERMS.split(","), StateData(states.displacement, states.velocity, states.sample_rate)
    )
    design = band(np.column_stack([columns, states.acceleration]))[used]
    target = band(stream_recording.force)[used]
    scale = np.sqrt(np.mean(design**2, axis=0))
    expected = np.linalg.lstsq(design / scale, target, rcond=None)[0] / scale
    streamed = identify_stream(
        ArraySource.of_recording(stream_recording), fit_mass=True, terms=TERMS, chunk_size=400
    )
    got = [*(streamed.parameters[n].value for n in TERMS.split(",")), streamed.model.mass.value]
    for name, value, want in zip([*TERMS.split(","), "mass"], got, expected, strict=True):
        _close(value, want, f"{name} [SI]")


@pytest.mark.parametrize("chunk_size", [16, 64, 500])
@pytest.mark.parametrize("backward", [False, True])
def test_windowed_band_filter_equals_the_whole_record_filter(
    stream_recording, chunk_size, backward
):
    """The chunks' filtered rows, arriving forward or backward, equal the band filter on the
    whole record's samples settle:n (rows before settle unfiltered; the rows outside the
    fit, here a random fifth, zeroed first), to rounding."""
    source = ArraySource.of_recording(stream_recording)
    plan = plan_identification(source, fit_mass=True, terms="k1,k3", chunk_size=chunk_size)
    band = band_of(source, plan)
    assert band.apply is not None and band.overlap > 64  # a window spans several chunks
    rng = np.random.default_rng(5)
    raw = rng.standard_normal((plan.n_samples, 4))
    mask = rng.random(plan.n_samples) > 0.2

    def used_rows(index, rows):
        return mask[slice(*plan.chunks[index])]

    order = range(len(plan.chunks))
    order = reversed(order) if backward else order
    pieces = ((i, raw[slice(*plan.chunks[i])]) for i in order)
    got = np.empty((plan.n_samples, 2))
    seen = []
    for index, rows, filtered, used in filtered_chunks(plan, pieces, band, used_rows):
        np.testing.assert_array_equal(rows, raw[slice(*plan.chunks[index])])
        np.testing.assert_array_equal(used, mask[slice(*plan.chunks[index])])
        got[slice(*plan.chunks[index])] = filtered[:, 2:]  # x'', F after the 2 term columns
        seen.append(index)
    assert sorted(seen) == list(range(len(plan.chunks)))
    settle = plan.settle_samples
    expected = raw[:, 2:].copy()
    expected[settle:] = band.apply(expected[settle:], mask[settle:])
    scale = np.max(np.abs(expected))
    _close(got, expected, f"chunk {chunk_size}", rtol=0, atol=1e-13 * scale)
    unfiltered = BandFilter(None, 0)
    pieces = ((i, raw[slice(*plan.chunks[i])]) for i in range(len(plan.chunks)))
    for _, rows, filtered, _ in filtered_chunks(plan, pieces, unfiltered, used_rows):
        np.testing.assert_array_equal(filtered[:, 2:], rows[:, 2:])


def test_cli_chunked_fit_mass_equals_in_memory(stream_recording, tmp_path, capsys):
    """``identify FILE --fit-mass --estimator observer`` and the same with ``--chunk-size``
    (no gain restoration with the observer: the same method on both engines)."""
    from forcestate.cli import main

    path = tmp_path / "rec.npz"
    np.savez(
        path,
        time=stream_recording.time,
        **{r.value: c.data for r, c in stream_recording.channels.items()},
    )
    common = ["identify", str(path), "--fit-mass", "--terms", TERMS, "--estimator", "observer"]
    assert main([*common, "--quiet", "--json", str(tmp_path / "memory.json")]) == 0
    for size in ("100", "1000"):
        out = tmp_path / f"chunked{size}.json"
        assert main([*common, "--quiet", "--chunk-size", size, "--json", str(out)]) == 0
        a = json.loads((tmp_path / "memory.json").read_text())
        b = json.loads(out.read_text())
        assert b["options"]["fit_mass"] is True and not b["mass"].get("fixed", False)
        for name in ("mass", *TERMS.split(",")):
            ref = a["mass"] if name == "mass" else a["parameters"][name]
            got = b["mass"] if name == "mass" else b["parameters"][name]
            for key in ("value", "stderr"):
                _close(got[key], ref[key], f"--chunk-size {size}: {name} {key} [SI]")
    assert main([*common, "--mass", "0.9", "--chunk-size", "500"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not both" in err[0], err
    # on a 2-worker LocalCluster: one task a chunk, each reading its filter window
    out = tmp_path / "dask.json"
    assert main([*common, "--quiet", "--chunk-size", "300", "--dask", "--json", str(out)]) == 0
    a, b = json.loads((tmp_path / "memory.json").read_text()), json.loads(out.read_text())
    assert b["options"]["engine"] == "dask"
    for name in ("mass", *TERMS.split(",")):
        ref = a["mass"] if name == "mass" else a["parameters"][name]
        got = b["mass"] if name == "mass" else b["parameters"][name]
        for key in ("value", "stderr"):
            _close(got[key], ref[key], f"--dask: {name} {key} [SI]")


# 50-sample chunks on Dask: ~800 tasks, about a minute; in make test-all (slow)
@pytest.mark.parametrize(("estimator", "chunk_size"), [
    pytest.param("observer", 50, marks=pytest.mark.slow), ("observer", 700), ("smoother", 700),
])  # fmt: skip
def test_dask_fitted_mass(stream_recording, estimator, chunk_size):
    """On Dask (its threads here; the CLI test runs a LocalCluster) the observer's chunks
    run the fitted mass's passes as tasks, each reading the chunks of its filter window (about
    9 at 50 samples a chunk); the smoother streams on the client.  Both equal memory."""
    pytest.importorskip("dask")
    from forcestate.stream.distributed import identify_dask

    reference = identify(stream_recording, fit_mass=True, terms=TERMS, estimator=estimator)
    streamed = identify_dask(
        ArraySource.of_recording(stream_recording),
        fit_mass=True,
        terms=TERMS,
        chunk_size=chunk_size,
        estimator=estimator,
    )
    assert_same_fitted_mass(reference, streamed, f"dask {estimator}/{chunk_size}")
    assert streamed.options["engine"] == ("dask" if estimator == "observer" else "chunked")


def test_broadband_force_fits_the_mass_without_a_band_filter():
    """A force whose band reaches past 0.04 fs has no band filter in memory (cut-off above
    0.4 fs): the streamed fit then takes the raw rows, and still equals it."""
    from forcestate.fit.problem import band_filter

    force = 50.0 * np.random.default_rng(1).standard_normal(20000)  # white: up to fs / 2
    sim = simulate({"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10}, 0.9, force, 1000.0)
    noise = {"force": 0.01, "acceleration": 0.01, "displacement": 0.01}
    rec = measure(sim, noise=noise, rng=np.random.default_rng(3))
    reference = identify(rec, fit_mass=True, terms="k1,b1,k3", estimator="observer")
    assert band_filter(rec, reference.states, reference.used) is None
    source = ArraySource.of_recording(rec)
    assert band_of(source, plan_identification(source, fit_mass=True, terms="k1")).apply is None
    streamed = identify_stream(source, fit_mass=True, terms="k1,b1,k3", chunk_size=3000)
    assert_same_fitted_mass(reference, streamed, "no band filter")


def test_batch_refuses_a_fitted_mass(stream_recording):
    pytest.importorskip("dask")
    from forcestate.stream.distributed import identify_batch

    source = ArraySource.of_recording(stream_recording)
    with pytest.raises(InputError, match="given mass"):
        identify_batch([source, source], mass=None, fit_mass=True, terms=TERMS)
