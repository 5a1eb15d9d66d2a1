"""Chunked identification equals the in-memory pipeline (relative 1e-9)."""

from __future__ import annotations

import numpy as np
import pytest

from forcestate.errors import InputError
from forcestate.excitation import modulated_sine
from forcestate.forcemap import cell_index
from forcestate.pipeline import identify
from forcestate.simulate import measure, simulate
from forcestate.stream import (
    TERM_CODES,
    ArraySource,
    basis_rows,
    empty_sums,
    identify_arrays,
    identify_stream,
)
from forcestate.stream.source import sums_of_chunk
from forcestate.terms import StateData, design_matrix

TRUTH = {"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10, "f_f": 5.0}
TERMS = "k1,b1,k3,f_f"
RTOL = 1e-9


def _truth():
    ex = modulated_sine(10.0, 100.0, 30, 1000.0)
    return simulate(TRUTH, 0.9, ex.force, ex.sample_rate)


def _true_motion_frequency(rows):
    """sqrt(mean x'^2 / mean x^2) / (2 pi) [Hz] of the simulator's true motion on ``rows``."""
    sim = _truth()
    v, x = sim.velocity[rows], sim.displacement[rows]
    return float(np.sqrt(np.mean(v**2) / np.mean(x**2)) / (2 * np.pi))


@pytest.fixture(scope="module")
def noisy_recording():
    sim = _truth()
    noise = {"force": 0.01, "acceleration": 0.01, "displacement": 0.01, "velocity": 0.01}
    roles = ("force", "acceleration", "displacement", "velocity")
    return measure(sim, roles=roles, noise=noise, rng=np.random.default_rng(3))


def _without_velocity(recording):
    from forcestate.recording import Recording

    return Recording.from_arrays(
        sample_rate=recording.sample_rate,
        force=recording.force,
        acceleration=recording.acceleration,
        displacement=recording.displacement,
    )


def _assert_same(reference, streamed, *, err, asked_no_intervals=False, frequency_rtol=0.02):
    expected = reference.model.values()
    got = streamed.model.values()
    for name, value in expected.items():
        np.testing.assert_allclose(got[name], value, rtol=RTOL, atol=0, err_msg=f"{err} {name}")
    for field in ("rms_residual", "r2", "normalised_residual", "condition_number"):
        np.testing.assert_allclose(
            getattr(streamed.fit, field),
            getattr(reference.fit, field),
            rtol=RTOL,
            atol=0,
            err_msg=f"{err} {field}",
        )
    assert streamed.fit.n_used == reference.fit.n_used, err
    assert streamed.fit.n_excluded == reference.fit.n_excluded, err
    np.testing.assert_array_equal(streamed.force_map.count, reference.force_map.count, err_msg=err)
    if reference.fit.on == "samples" and reference.analysis is not None:
        got_analysis, ref_analysis = streamed.analysis, reference.analysis
        assert got_analysis is not None, err
        for name, value in ref_analysis.mass_sensitivity.items():
            np.testing.assert_allclose(
                got_analysis.mass_sensitivity[name],
                value,
                rtol=RTOL,
                atol=0,
                err_msg=f"{err} d{name}/dM",
            )
        for field in ("inertial_force_ratio", "natural_frequency", "mass_uncertainty"):
            np.testing.assert_allclose(
                getattr(got_analysis, field),
                getattr(ref_analysis, field),
                rtol=RTOL,
                atol=0,
                err_msg=f"{err} {field}",
            )
        if reference.engine == "memory":
            # streamed: the RMS frequency of the motion on the fitted rows, checked against
            # the simulator's true motion on the same rows (the in-memory fit's, which the
            # stream shares: equal counts above); 2 % for the estimated states' errors
            np.testing.assert_allclose(
                got_analysis.test_frequency,
                _true_motion_frequency(reference.used),
                rtol=frequency_rtol,
                atol=0,
                err_msg=f"{err} motion frequency [Hz]",
            )
        else:  # two streamed results: the same definition, to rounding
            np.testing.assert_allclose(
                got_analysis.test_frequency,
                ref_analysis.test_frequency,
                rtol=RTOL,
                atol=0,
                err_msg=f"{err} motion frequency [Hz]",
            )
    if reference.uncertainty is None:
        # only when the in-memory fit was asked for none (uncertainty=False, which the
        # stream has no option for): the stream's intervals are then not compared
        assert asked_no_intervals, err
    else:  # batch means (samples) or the cell sandwich (map) equal the in-memory ones
        assert streamed.uncertainty.method == reference.uncertainty.method, err
        assert streamed.uncertainty is not None, err
        for name in expected:
            ref, got = reference.model.parameters[name], streamed.model.parameters[name]
            np.testing.assert_allclose(
                got.stderr, ref.stderr, rtol=RTOL, atol=0, err_msg=f"{err} stderr {name}"
            )
            np.testing.assert_allclose(
                got.ci95, ref.ci95, rtol=RTOL, atol=0, err_msg=f"{err} ci95 {name}"
            )
        np.testing.assert_allclose(
            streamed.uncertainty.correlation,
            reference.uncertainty.correlation,
            rtol=0,
            atol=1e-9,
            err_msg=f"{err} correlations",
        )
    for attr in ("total", "total_squares", "displacement_edges", "velocity_edges"):
        np.testing.assert_allclose(
            getattr(streamed.force_map, attr),
            getattr(reference.force_map, attr),
            rtol=RTOL,
            atol=1e-12 * np.max(np.abs(getattr(reference.force_map, attr))),
            err_msg=f"{err} map {attr}",
        )


@pytest.mark.parametrize("fit_on", ["samples", "map"])
@pytest.mark.parametrize(
    ("chunk_size", "cache_bytes", "workers"),
    [
        (17, 0, 1),  # chunk walk, filter re-run in passes 2 and 3
        (1000, 0, 2),
        (1000, 1 << 30, 1),  # in memory: one span
        (1 << 20, 1 << 30, 2),  # in memory: two spans, filter state carried across
        (1000, 1 << 30, 7),
    ],
)
def test_stream_equals_in_memory(noisy_recording, fit_on, chunk_size, cache_bytes, workers):
    recording = _without_velocity(noisy_recording)
    reference = identify(recording, mass=0.9, terms=TERMS, fit_on=fit_on, estimator="observer")
    streamed = identify_arrays(
        recording.force,
        recording.acceleration,
        recording.displacement,
        sample_rate=recording.sample_rate,
        mass=0.9,
        terms=TERMS,
        fit_on=fit_on,
        chunk_size=chunk_size,
        cache_bytes=cache_bytes,
        workers=workers,
    )
    _assert_same(reference, streamed, err=f"{fit_on}/{chunk_size}/{cache_bytes}/{workers}")
    engine = "threads" if cache_bytes else "chunked"
    assert streamed.to_dict()["options"]["engine"] == engine


@pytest.mark.parametrize("augmented", [True, False])
def test_stream_with_velocity_channel_and_without_bias_state(noisy_recording, augmented):
    rec = noisy_recording
    options = {"test_frequency": 12.0, "augmented": augmented}
    reference = identify(
        rec,
        mass=0.9,
        terms=TERMS,
        estimator="observer",
        estimator_options=options,
        uncertainty=False,
    )
    streamed = identify_arrays(
        rec.force,
        rec.acceleration,
        rec.displacement,
        velocity=rec.velocity,
        sample_rate=rec.sample_rate,
        mass=0.9,
        terms=TERMS,
        chunk_size=333,
        workers=2,
        **options,
    )
    # with a velocity channel each measurement corrects its own state: the figure is
    # within 0.1 % of the true motion's (12.242 against 12.251 Hz without the bias state;
    # 5 % below, 11.64 Hz, with the pole-placed gains this design replaced)
    rtol = 0.02
    _assert_same(
        reference,
        streamed,
        err=f"velocity, augmented={augmented}",
        asked_no_intervals=True,
        frequency_rtol=rtol,
    )
    chunked = identify_arrays(
        rec.force,
        rec.acceleration,
        rec.displacement,
        velocity=rec.velocity,
        sample_rate=rec.sample_rate,
        mass=0.9,
        terms=TERMS,
        chunk_size=333,
        cache_bytes=0,
        **options,
    )
    _assert_same(
        reference,
        chunked,
        err=f"velocity, chunks, augmented={augmented}",
        asked_no_intervals=True,
        frequency_rtol=rtol,
    )


def _chunk_walk(rec):
    """The record's arrays walked in the chunks the file tests read (equal to the last bit)."""
    arrays = (rec.force, rec.acceleration, rec.displacement)
    return identify_arrays(
        *arrays,
        sample_rate=rec.sample_rate,
        mass=0.9,
        terms=TERMS,
        chunk_size=500,
        cache_bytes=0,
    )


def test_hdf5_record_streams_like_arrays(noisy_recording, tmp_path):
    h5py = pytest.importorskip("h5py")
    rec = _without_velocity(noisy_recording)
    path = tmp_path / "record.h5"
    with h5py.File(path, "w") as handle:
        handle.attrs["sample_rate"] = rec.sample_rate
        for role in ("force", "acceleration", "displacement"):
            handle.create_dataset(role, data=getattr(rec, role), chunks=(256,))
    from_file = identify_stream(
        path, mass=0.9, terms=TERMS, chunk_size=500, cache_bytes=0, workers=2
    )
    assert from_file.model.values() == _chunk_walk(rec).model.values()
    spans = identify_arrays(
        rec.force,
        rec.acceleration,
        rec.displacement,
        sample_rate=rec.sample_rate,
        mass=0.9,
        terms=TERMS,
        workers=2,
    )
    _assert_same(from_file, spans, err="file chunks vs in-memory spans")
    assert spans.to_dict()["options"]["engine"] == "threads"
    assert from_file.to_dict()["recording"]["n_samples"] == rec.n_samples
    assert "k3" in from_file.summary()


def test_zarr_record_streams_like_arrays(noisy_recording, tmp_path, capsys):
    zarr = pytest.importorskip("zarr")
    from forcestate.cli import main

    rec = _without_velocity(noisy_recording)
    path = tmp_path / "record.zarr"
    group = zarr.open_group(str(path), mode="w")
    group.attrs["sample_rate"] = rec.sample_rate
    for role in ("force", "acceleration", "displacement"):
        group.create_array(role, data=getattr(rec, role), chunks=(256,))
    from_file = identify_stream(path, mass=0.9, terms=TERMS, chunk_size=500, cache_bytes=0)
    assert from_file.model.values() == _chunk_walk(rec).model.values()
    # the CLI streams a Zarr record whatever its size (no other reader reads Zarr)
    args = ["identify", str(path), "--mass", "0.9", "--terms", TERMS, "--estimator", "observer"]
    assert main(args) == 0
    assert "is a Zarr record" in capsys.readouterr().out


def test_map_fit_intervals_agree_between_engines(noisy_recording):
    """The streamed map fit reports the in-memory map fit's intervals (the sandwich over the
    cell means, HAC with bandwidth 0), from the merged cell sums of 1000-sample chunks."""
    recording = _without_velocity(noisy_recording)
    reference = identify(recording, mass=0.9, terms=TERMS, fit_on="map", estimator="observer")
    streamed = identify_arrays(
        recording.force,
        recording.acceleration,
        recording.displacement,
        sample_rate=recording.sample_rate,
        mass=0.9,
        terms=TERMS,
        fit_on="map",
        chunk_size=1000,
    )
    assert reference.uncertainty is not None, "the in-memory map fit gives intervals"
    assert streamed.uncertainty is not None, "the streamed map fit gives no intervals"
    assert streamed.uncertainty.method == reference.uncertainty.method == "hac"
    assert streamed.uncertainty.bandwidth == reference.uncertainty.bandwidth == 0
    _assert_same(reference, streamed, err="map fit")  # values, stderr, ci95, correlations
    # independent reference: the textbook HC0 sandwich (X'X)^-1 X' diag(r^2) X (X'X)^-1 on
    # the cell means, formed here with numpy from the in-memory states and map
    fmap, states, used = reference.force_map, reference.states, reference.used
    cell = cell_index(
        states.displacement[used],
        states.velocity[used],
        fmap.displacement_edges,
        fmap.velocity_edges,
    )
    columns = design_matrix(
        TERMS.split(","), StateData(states.displacement, states.velocity, states.sample_rate), {}
    )[used]
    count = fmap.count.ravel()
    full = count >= fmap.min_count
    inside = cell >= 0
    design = (
        np.column_stack(
            [
                np.bincount(cell[inside], weights=col[inside], minlength=count.size)
                for col in columns.T
            ]
        )[full]
        / count[full, None]
    )
    target = fmap.total.ravel()[full] / count[full]
    scale = np.linalg.norm(design, axis=0)  # unit columns: the normal equations conditioned
    unit = design / scale
    coef = np.linalg.lstsq(unit, target, rcond=None)[0] / scale
    residual = target - design @ coef
    bread = np.linalg.inv(unit.T @ unit)
    covariance = bread @ (unit.T * residual**2) @ unit @ bread / np.outer(scale, scale)
    np.testing.assert_allclose(
        [streamed.model.parameters[n].stderr for n in TERMS.split(",")],
        np.sqrt(np.diag(covariance)),
        rtol=1e-9,
        atol=0,
        err_msg="map fit stderr against the numpy HC0 sandwich",
    )


def test_compiled_bases_match_the_term_registry():
    rng = np.random.default_rng(0)
    x = rng.uniform(-2e-3, 2e-3, 500)
    v = rng.uniform(-0.1, 0.1, 500)
    v[:5] = 0.0
    names = tuple(TERM_CODES)
    codes = np.array([TERM_CODES[n] for n in names], dtype=np.int64)
    shape = {"x_db": 5e-4, "v_s": 0.02}
    compiled = basis_rows(x, v, codes, shape["x_db"], shape["v_s"])
    reference = design_matrix(names, StateData(x, v, 1000.0), shape)
    for j, name in enumerate(names):
        np.testing.assert_allclose(
            compiled[:, j], reference[:, j], rtol=1e-14, atol=0, err_msg=f"basis {name}"
        )


def test_fit_sums_merge_adds_rows():
    """Two chunks' merged sums equal numpy's sums over all used rows at once."""
    rng = np.random.default_rng(4)
    n, threshold = 600, 0.01
    x, v = rng.uniform(-2e-3, 2e-3, n), rng.uniform(-0.1, 0.1, n)
    force, ft = rng.normal(0, 50, n), rng.normal(0, 40, n)
    names, shape = ("preload", "k1", "b1", "k3", "f_f"), {}
    states = np.column_stack([x, v, np.zeros(n)])
    first, cut = 7, 250
    head = sums_of_chunk(states[:cut], ft[:cut], first, threshold, names, shape, force[:cut])
    tail = sums_of_chunk(states[cut:], ft[cut:], 0, threshold, names, shape, force[cut:])
    merged = empty_sums(names).merged(head).merged(tail)
    used = np.abs(v) >= threshold
    used[:first] = False
    a = np.column_stack([np.ones(n), x, v, x**3, np.sign(v)])[used]
    inertial = (force - ft)[used]
    assert merged.n_used == int(used.sum()), merged.n_used
    scale = np.max(np.abs(a), axis=0)  # per column unit (N, m, m/s, m^3, 1)
    np.testing.assert_allclose(
        merged.gram / np.outer(scale, scale),
        a.T @ a / np.outer(scale, scale),
        rtol=1e-11,
        atol=1e-11 * used.sum(),
        err_msg="A^T A [column units squared]",
    )
    np.testing.assert_allclose(
        merged.cross / scale,
        a.T @ ft[used] / scale,
        rtol=1e-11,
        atol=1e-11 * used.sum() * 40,
        err_msg="A^T F_T [N x column unit]",
    )
    np.testing.assert_allclose(
        merged.target_sum, ft[used].sum(), rtol=0, atol=1e-9 * n * 40, err_msg="sum F_T [N]"
    )
    np.testing.assert_array_equal(
        merged.extremes, [x[used].min(), x[used].max(), v[used].min(), v[used].max()]
    )
    p = len(names)
    expected_inertia = [
        *(a.T @ inertial),
        inertial @ inertial,
        force[used] @ force[used],
        x[used] @ x[used],
        v[used] @ v[used],
    ]
    np.testing.assert_allclose(
        merged.inertia[p:],
        expected_inertia[p:],
        rtol=1e-11,
        atol=0,
        err_msg="sums of (M x'')^2 [N^2], F^2 [N^2], x^2 [m^2], x'^2 [m^2/s^2]",
    )
    np.testing.assert_allclose(
        merged.inertia[:p] / scale,
        np.asarray(expected_inertia[:p]) / scale,
        rtol=1e-11,
        atol=1e-11 * used.sum() * 60,
        err_msg="A^T M x'' [N x column unit]",
    )
    with pytest.raises(InputError, match="different term lists"):
        merged.merged(empty_sums(("b1",)))


def test_user_errors_are_input_errors(tmp_path):
    n = 200
    source = ArraySource(100.0, np.ones(n), np.zeros(n), np.zeros(n))
    with pytest.raises(InputError, match="kappa"):
        identify_stream(source, mass=1.0, terms="k1,kappa", shape={"p": 1.0}, test_frequency=1)
    with pytest.raises(InputError, match="chunk size"):
        identify_stream(source, mass=1.0, terms="k1", chunk_size=4, test_frequency=1.0)
    with pytest.raises(InputError, match=r"\.h5"):
        identify_stream(tmp_path / "record.csv", mass=1.0, terms="k1")
    h5py = pytest.importorskip("h5py")
    path = tmp_path / "partial.h5"
    with h5py.File(path, "w") as handle:
        handle.create_dataset("force", data=np.ones(n))
    with pytest.raises(InputError, match="no motion channel"):  # as read whole
        identify_stream(path, mass=1.0, terms="k1")


def test_cli_identify_chunk_size_and_dask(noisy_recording, tmp_path, capsys):
    h5py = pytest.importorskip("h5py")
    from forcestate.cli import main

    rec = _without_velocity(noisy_recording)
    path = tmp_path / "record.h5"
    with h5py.File(path, "w") as handle:
        handle.attrs["sample_rate"] = rec.sample_rate
        for role in ("force", "acceleration", "displacement"):
            handle.create_dataset(role, data=getattr(rec, role))
    args = ["identify", str(path), "--mass", "0.9", "--terms", TERMS, "--chunk-size", "700"]
    assert main([*args, "--json", str(tmp_path / "out.json")]) == 0
    assert "k3" in capsys.readouterr().out
    assert (tmp_path / "out.json").is_file()
    assert main([*args, "--quiet", "--dask"]) == 0
    assert (
        main(
            [
                "identify",
                str(tmp_path / "x.csv"),
                "--mass",
                "1",
                "--terms",
                "k1",
                "--chunk-size",
                "100",
            ]
        )
        == 2
    )


@pytest.mark.parametrize(
    ("fit_on", "chunk_size", "cache_bytes"),
    [("samples", 777, 0), ("map", 777, 1 << 30), ("samples", 1 << 20, 0)],
)
def test_smoother_stream_equals_in_memory(noisy_recording, fit_on, chunk_size, cache_bytes):
    recording = _without_velocity(noisy_recording)
    reference = identify(
        recording,
        mass=0.9,
        terms=TERMS,
        fit_on=fit_on,
        estimator="smoother",  # the in-band gain restored by both (the default)
    )
    streamed = identify_arrays(
        recording.force,
        recording.acceleration,
        recording.displacement,
        sample_rate=recording.sample_rate,
        mass=0.9,
        terms=TERMS,
        fit_on=fit_on,
        chunk_size=chunk_size,
        estimator="smoother",
        cache_bytes=cache_bytes,
    )
    _assert_same(reference, streamed, err=f"smoother {fit_on}/{chunk_size}/{cache_bytes}")
    assert streamed.to_dict()["estimation"]["estimator"] == "smoother"


def test_smoother_stream_with_velocity_channel(noisy_recording):
    rec = noisy_recording
    reference = identify(rec, mass=0.9, terms=TERMS, estimator="smoother", uncertainty=False)
    streamed = identify_arrays(
        rec.force,
        rec.acceleration,
        rec.displacement,
        velocity=rec.velocity,
        sample_rate=rec.sample_rate,
        mass=0.9,
        terms=TERMS,
        chunk_size=500,
        estimator="smoother",
    )
    _assert_same(reference, streamed, err="smoother with velocity", asked_no_intervals=True)


def test_smoother_stream_rejects_observer_options(noisy_recording):
    rec = _without_velocity(noisy_recording)
    arrays = (rec.force, rec.acceleration, rec.displacement)
    common = {"sample_rate": rec.sample_rate, "mass": 0.9, "terms": TERMS}
    with pytest.raises(InputError, match="observer"):
        identify_arrays(*arrays, **common, estimator="smoother", test_frequency=10.0)
    with pytest.raises(InputError, match="unknown smoother option"):
        identify_arrays(*arrays, **common, estimator="smoother", estimator_options={"q": 1})
    with pytest.raises(InputError, match="observer or the smoother"):
        identify_arrays(*arrays, **common, estimator="none")


def test_cli_streams_large_hdf5_automatically(noisy_recording, tmp_path, capsys, monkeypatch):
    h5py = pytest.importorskip("h5py")
    import json

    from forcestate import cli, cli_stream

    rec = _without_velocity(noisy_recording)
    path = tmp_path / "record.h5"
    with h5py.File(path, "w") as handle:
        handle.attrs["sample_rate"] = rec.sample_rate
        for role in ("force", "acceleration", "displacement"):
            handle.create_dataset(role, data=getattr(rec, role))
    monkeypatch.setattr(cli_stream, "STREAM_THRESHOLD_BYTES", 1024)
    out = tmp_path / "out.json"
    args = ["identify", str(path), "--mass", "0.9", "--terms", TERMS, "--json", str(out)]
    assert cli.main(args) == 0
    assert "streaming:" in capsys.readouterr().out
    written = json.loads(out.read_text())
    assert "streaming" in written["options"]
    assert written["estimation"]["estimator"] == "smoother"
    reference = identify(rec, mass=0.9, terms=TERMS, estimator="smoother", uncertainty=False)
    for name, value in reference.model.values().items():
        np.testing.assert_allclose(
            written["parameters"][name]["value"], value, rtol=RTOL, atol=0, err_msg=name
        )
    # a fitted mass streams too; an option the streaming path does not support keeps the
    # in-memory identify
    assert cli.main(["identify", str(path), "--fit-mass", "--terms", TERMS]) == 0
    assert "streaming:" in capsys.readouterr().out
    assert cli.main(["identify", str(path), "--mass", "0.9", "--terms", "auto"]) == 0
    assert "streaming:" not in capsys.readouterr().out


def test_cli_streams_large_records_of_any_format(noisy_recording, tmp_path, capsys, monkeypatch):
    """A record read whole (here NPZ) over the threshold is streamed from memory; so is
    any format with --chunk-size."""
    import json

    from forcestate import cli, cli_stream
    from forcestate.io import read_recording

    rec = _without_velocity(noisy_recording)
    path = tmp_path / "record.npz"
    np.savez(
        path,
        time=np.arange(rec.n_samples) / rec.sample_rate,
        force=rec.force,
        acceleration=rec.acceleration,
        displacement=rec.displacement,
    )
    as_read = read_recording(path)
    reference = identify_arrays(
        as_read.force,
        as_read.acceleration,
        as_read.displacement,
        sample_rate=as_read.sample_rate,
        mass=0.9,
        terms=TERMS,
        estimator="smoother",
    )
    monkeypatch.setattr(cli_stream, "STREAM_THRESHOLD_BYTES", 1024)
    out = tmp_path / "auto.json"
    args = ["identify", str(path), "--mass", "0.9", "--terms", TERMS]
    assert cli.main([*args, "--json", str(out)]) == 0
    assert "holds channels of" in capsys.readouterr().out
    written = json.loads(out.read_text())
    assert "streaming" in written["options"]
    for name, value in reference.model.values().items():
        np.testing.assert_allclose(
            written["parameters"][name]["value"], value, rtol=RTOL, atol=0, err_msg=name
        )
    chunked = tmp_path / "chunked.json"
    assert cli.main([*args, "--chunk-size", "500", "--quiet", "--json", str(chunked)]) == 0
    got = json.loads(chunked.read_text())["parameters"]
    for name, value in reference.model.values().items():
        np.testing.assert_allclose(got[name]["value"], value, rtol=RTOL, atol=0, err_msg=name)
    # the mass fitted streams too; a shape parameter fitted: the streaming engine cannot,
    # so in memory
    assert cli.main(["identify", str(path), "--fit-mass", "--terms", TERMS]) == 0
    assert "holds channels of" in capsys.readouterr().out
    assert cli.main([*args[:4], "--terms", "k1,b1,k_db"]) == 0
    assert "streaming:" not in capsys.readouterr().out
    assert cli.main([*args[:2], "--terms", TERMS, "--chunk-size", "500"]) == 2
    assert "give --mass KG, or --fit-mass" in capsys.readouterr().err


def _write_h5(path, rec, scale=None):
    h5py = pytest.importorskip("h5py")
    with h5py.File(path, "w") as handle:
        handle.attrs["sample_rate"] = rec.sample_rate
        for role in ("force", "acceleration", "displacement"):
            handle.create_dataset(role, data=getattr(rec, role) * (scale or {}).get(role, 1.0))


def test_streamed_records_are_checked_as_records_read_whole(noisy_recording, tmp_path, capsys):
    """A displacement in mm labelled m: the same one-line refusal in memory, streamed, batch."""
    from forcestate.cli import main

    path = tmp_path / "mm.h5"
    _write_h5(path, _without_velocity(noisy_recording), {"displacement": 1e3})
    base = ["--mass", "0.9", "--terms", TERMS, "--quiet"]
    messages = []
    for args in (
        ["identify", str(path), *base],
        ["identify", str(path), *base, "--chunk-size", "700"],
        ["batch", str(path), *base],
    ):
        assert main(args) == 2, args
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1, err
        messages.append(err[0])
    assert "suggests mm vs m" in messages[0]
    assert messages[1] == messages[0] == messages[2]


@pytest.mark.parametrize(
    ("extra", "phrase"),
    [
        (["--mass", "0.9", "--fit-mass"], "--fit-mass"),
        (["--mass", "0.9", "--terms", "auto"], "--terms auto with a searched shape parameter"),
        (["--mass", "0.9", "--refine", "simulation"], "--refine"),
        (["--mass", "0.9", "--estimator", "none"], "--estimator none"),
    ],
)
def test_options_the_streaming_engine_lacks_are_refused(
    noisy_recording, tmp_path, capsys, extra, phrase
):
    from forcestate.cli import main

    path = tmp_path / "record.h5"
    _write_h5(path, _without_velocity(noisy_recording))
    args = ["identify", str(path), "--terms", TERMS, *extra, "--chunk-size", "700"]
    assert main([*args, "--json", str(tmp_path / "out.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and phrase in err[0], err
    assert not (tmp_path / "out.json").exists()


def test_streamed_fit_equals_numpy_lstsq_on_the_column_scaled_design():
    """The streamed normal-equation solve against a plain lstsq on the whole design, 1e5."""
    ex = modulated_sine(10.0, 100.0, 1000, 1000.0)  # 1e5 samples
    sim = simulate(TRUTH, 0.9, ex.force, ex.sample_rate)
    noise = {"force": 0.01, "acceleration": 0.01, "displacement": 0.01}
    recording = measure(sim, noise=noise, rng=np.random.default_rng(11))
    reference = identify(recording, mass=0.9, terms=TERMS, estimator="observer")
    streamed = identify_arrays(
        recording.force,
        recording.acceleration,
        recording.displacement,
        sample_rate=recording.sample_rate,
        mass=0.9,
        terms=TERMS,
        chunk_size=7000,
        cache_bytes=0,
    )
    states, used = reference.states, reference.used
    design = design_matrix(
        TERMS.split(","), StateData(states.displacement, states.velocity, states.sample_rate)
    )[used]
    target = (recording.force - 0.9 * states.acceleration)[used]
    scale = np.sqrt(np.mean(design**2, axis=0))
    coefficients = np.linalg.lstsq(design / scale, target, rcond=None)[0] / scale
    got = streamed.model.values()
    for name, value in zip(TERMS.split(","), coefficients, strict=True):
        np.testing.assert_allclose(got[name], value, rtol=1e-9, atol=0, err_msg=name)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"mass": None}, "a mass is needed"),
        ({"mass": "heavy"}, "mass must be a number"),
        ({"mass": 1.0, "fit_mass": True}, "not both"),
        ({"mass": 1.0, "covariance": "hac"}, "choice of covariance"),
        ({"mass": 1.0, "objective": "displacement"}, "displacement objective"),
    ],
)
def test_streamed_api_refuses_what_it_lacks_with_an_input_error(options, message):
    n = 2000
    time = np.arange(n) / 1000.0
    displacement = 1e-3 * np.sin(2 * np.pi * 5.0 * time)
    acceleration = -((2 * np.pi * 5.0) ** 2) * displacement
    with pytest.raises(InputError, match=message):
        identify_arrays(
            1e5 * displacement, acceleration, displacement, sample_rate=1000.0, **options
        )
