"""A record in the streaming layout gets, streamed (``--chunk-size``, ``batch``, Zarr),
the refusals and warnings of the same file read whole: one line, exit 2, the same words;
never a traceback, never a silently different sample rate (tests/test_stream_checks.py
checks the pieces; tests/test_stream_time_column.py the time datasets)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from forcestate.cli import main

h5py = pytest.importorskip("h5py")

FS = 1000.0  # [Hz]
BASE = ["--mass", "0.9", "--terms", "k1,b1,k3", "--quiet"]
ROLES = ("force", "acceleration", "displacement")


def _columns(recording, **changes) -> dict:
    """The record's SI columns by role, ``changes`` replacing some (None drops one)."""
    columns = {role: np.array(getattr(recording, role)) for role in ROLES}
    columns.update(changes)
    return {role: values for role, values in columns.items() if values is not None}


def write_h5(path, columns: dict, attrs=None, extra=None):
    """An HDF5 file: ``columns`` as root datasets, ``attrs`` on the root (default the
    sample rate), ``extra(handle)`` adding anything else."""
    with h5py.File(path, "w") as handle:
        for key, value in ({"sample_rate": FS} if attrs is None else attrs).items():
            handle.attrs[key] = value
        for name, values in columns.items():
            handle.create_dataset(name, data=values)
        if extra is not None:
            extra(handle)
    return str(path)


def run(capsys, argv) -> tuple:
    """(exit code, the error lines, the JSON document or None) of a CLI run."""
    out = argv[1] + ".json"
    code = main([*argv, "--json", out])
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    errors = [line for line in err if line.startswith("forcestate: error")]
    document = None
    if code == 0:
        with open(out) as handle:
            document = json.load(handle)
    return code, errors, document


def assert_streamed_as_read_whole(capsys, path, extra=(), batch=True) -> tuple:
    """The file read whole, then streamed (``--chunk-size``, and ``batch``): the same exit
    code and error line; when accepted, the same rate and record warnings."""
    whole = run(capsys, ["identify", path, *BASE, *extra])
    runs = {"chunked": ["identify", path, *BASE, *extra, "--chunk-size", "700"]}
    if batch:
        runs["batch"] = ["batch", path, *BASE, *extra]
    for name, argv in runs.items():
        code, errors, document = run(capsys, argv)
        assert code == whole[0], (name, errors, whole[1])
        assert errors == whole[1], (name, errors, whole[1])
        if code == 0 and name == "chunked":
            expected, got = whole[2]["recording"], document["recording"]
            assert got["sample_rate"] == expected["sample_rate"], name
            assert got["warnings"] == expected["warnings"], name
    return whole


def _clipped(force, fraction):
    rail = fraction * np.abs(force).max()
    return np.clip(force, -rail, rail)


def _stuck(force):
    """Three samples stuck at the force's maximum (a few: a warning, not a refusal)."""
    force = np.array(force)
    peak = int(np.argmax(force))
    force[peak + 1 : peak + 3] = force[peak]
    return force


REFUSED = {  # file -> the phrase of the in-memory refusal
    "empty": ("only 0 samples; at least 16 are needed", lambda r: _columns(r, **empty(r))),
    "fifteen": ("only 15 samples", lambda r: {k: v[:15] for k, v in _columns(r).items()}),
    "strings": ("missing column 'force'", lambda r: _columns(r, force=np.array([b"a"] * 3001))),
    "complex": ("missing column 'force'", lambda r: _columns(r, force=r.force.astype(complex))),
    "compound": (
        "missing column 'force'",
        lambda r: _columns(r, force=np.zeros(3001, dtype=[("a", "f8"), ("b", "f8")])),
    ),
    "boolean": ("is clipped: 3001 samples", lambda r: _columns(r, force=r.force > 0)),
    "clipped force": (
        "channel 'force': is clipped",
        lambda r: _columns(r, force=_clipped(r.force, 0.7)),
    ),
    "clipped displacement": (
        "channel 'displacement': is clipped",
        lambda r: _columns(r, displacement=_clipped(r.displacement, 0.8)),
    ),
    "one cycle": (
        "excitation cycle(s); the force-state map needs at least 2",
        lambda r: {k: v[:100] for k, v in _columns(r).items()},
    ),
    "constant": ("is constant", lambda r: _columns(r, acceleration=np.full(3001, 0.5))),
    "overflow": ("overflow double-precision", lambda r: _columns(r, force=r.force * 1e160)),
}


def empty(recording) -> dict:
    return {role: np.zeros(0) for role in ROLES}


@pytest.mark.parametrize("case", sorted(REFUSED))
def test_refused_streamed_as_read_whole(stream_recording, tmp_path, capsys, case):
    phrase, columns = REFUSED[case]
    path = write_h5(tmp_path / "rec.h5", columns(stream_recording))
    code, errors, _ = assert_streamed_as_read_whole(capsys, path)
    assert code == 2 and len(errors) == 1 and phrase in errors[0], errors
    assert errors[0].startswith(f"forcestate: error: {path}: "), errors


@pytest.mark.parametrize(
    "extra",
    [
        lambda h: h.create_group("force").create_dataset("data", data=np.ones(3001)),
        lambda h: h.__setitem__("force", h5py.ExternalLink("absent.h5", "/force")),
    ],
    ids=["group", "broken link"],
)
def test_a_force_that_is_no_dataset_is_refused_alike(stream_recording, tmp_path, capsys, extra):
    path = write_h5(tmp_path / "rec.h5", _columns(stream_recording, force=None), extra=extra)
    code, errors, _ = assert_streamed_as_read_whole(capsys, path)
    assert code == 2 and "missing column 'force'" in errors[0], errors


def test_root_force_and_a_group_force_are_ambiguous_alike(stream_recording, tmp_path, capsys):
    """Item 9: /force and /raw/force: refused as read whole, not the root one taken."""
    force = stream_recording.force
    extra = lambda h: h.create_group("raw").create_dataset("force", data=force)  # noqa: E731
    path = write_h5(tmp_path / "rec.h5", _columns(stream_recording), extra=extra)
    code, errors, _ = assert_streamed_as_read_whole(capsys, path)
    assert code == 2 and "2 channels could be force (force, raw/force)" in errors[0], errors


@pytest.mark.parametrize(
    ("attrs", "accepted"),
    [
        ({"sample_rate": np.array([FS])}, True),  # a size-1 array: one number, as read whole
        ({"sample_rate": np.array([FS, FS])}, False),
        ({"sample_rate": "1000"}, False),
        ({"sample_rate": -1.0}, False),
        ({"fs": FS}, True),
        ({"dt": 1.0 / FS}, True),
    ],
    ids=["size-1 array", "two numbers", "string", "negative", "fs", "dt"],
)
def test_rate_attributes_are_read_alike(stream_recording, tmp_path, capsys, attrs, accepted):
    path = write_h5(tmp_path / "rec.h5", _columns(stream_recording), attrs=attrs)
    code, errors, document = assert_streamed_as_read_whole(capsys, path)
    assert (code == 0) == accepted, errors
    if accepted:
        assert document["recording"]["sample_rate"]["value"] == pytest.approx(FS, rel=1e-12)


def test_a_dataset_rate_is_compared_with_the_root_rate_the_others_inherit(
    stream_recording, tmp_path, capsys
):
    """Item 3: force states 2000 Hz, the root 1000 Hz: refused both ways (before, in
    memory ran at 2000 Hz and streamed at 1000 Hz)."""
    extra = lambda h: h["force"].attrs.__setitem__("sample_rate", 2 * FS)  # noqa: E731
    path = write_h5(tmp_path / "rec.h5", _columns(stream_recording), extra=extra)
    code, errors, _ = assert_streamed_as_read_whole(capsys, path)
    assert code == 2, errors
    assert "channels have different sample rates: 'force' 2000 Hz" in errors[0], errors
    assert "'acceleration' 1000 Hz (the file's)" in errors[0], errors


def test_an_agreeing_dataset_rate_is_accepted(stream_recording, tmp_path, capsys):
    extra = lambda h: h["force"].attrs.__setitem__("sample_rate", FS)  # noqa: E731
    path = write_h5(tmp_path / "rec.h5", _columns(stream_recording), extra=extra)
    code, errors, _ = assert_streamed_as_read_whole(capsys, path)
    assert code == 0, errors


@pytest.mark.parametrize(
    ("columns", "warning"),
    [
        (lambda r: {k: v[:400] for k, v in _columns(r).items()}, "excitation cycles; the map"),
        (lambda r: _columns(r, force=_stuck(r.force)), "channel 'force' may be clipped (3"),
    ],
    ids=["few cycles", "three samples stuck"],
)
def test_warnings_are_those_read_whole(stream_recording, tmp_path, capsys, columns, warning):
    path = write_h5(tmp_path / "rec.h5", columns(stream_recording))
    code, errors, document = assert_streamed_as_read_whole(capsys, path)
    assert code == 0, errors
    assert any(warning in w for w in document["recording"]["warnings"]), document["recording"]


def test_lenient_magnitude_warning_streamed_as_read_whole(stream_recording, tmp_path, capsys):
    """A displacement in mm labelled m: --lenient makes it a warning, the same both ways."""
    columns = _columns(stream_recording, displacement=stream_recording.displacement * 1e3)
    path = write_h5(tmp_path / "rec.h5", columns)
    code, errors, _ = assert_streamed_as_read_whole(capsys, path)
    assert code == 2 and "suggests mm vs m" in errors[0], errors
    code, errors, document = assert_streamed_as_read_whole(capsys, path, ["--lenient"])
    assert code == 0 and any("suggests mm vs m" in w for w in document["recording"]["warnings"])


def test_a_late_nan_in_a_long_record_is_named_at_its_record_sample(
    stream_recording, tmp_path, capsys
):
    """Item 4: a NaN past the middle 2^18 samples of a 300,000-sample record: the count
    of the whole record and the record's sample, as read whole."""
    columns = {role: np.tile(values, 100) for role, values in _columns(stream_recording).items()}
    columns["force"][290_123] = np.nan
    path = write_h5(tmp_path / "rec.h5", columns)
    code, errors, _ = assert_streamed_as_read_whole(capsys, path, batch=False)
    assert code == 2, errors
    assert "1 non-finite value(s) (1 NaN, 0 inf) of 300100, at sample(s) 290123" in errors[0]


# ----------------------------------------------------------------------------- Zarr
def write_zarr(path, columns: dict, attrs=None):
    zarr = pytest.importorskip("zarr", reason="zarr is not installed")
    group = zarr.open_group(str(path), mode="w")
    group.attrs.update({"sample_rate": FS} if attrs is None else attrs)
    for name, values in columns.items():
        group.create_array(name, data=values, chunks=(max(1, min(700, values.size)),))
    return str(path)


@pytest.mark.parametrize(
    "case", ["empty", "fifteen", "boolean", "clipped force", "one cycle", "constant"]
)
def test_zarr_is_refused_as_the_hdf5_record_read_whole(stream_recording, tmp_path, capsys, case):
    """Item 1: a Zarr record (streamed only) is refused in the words of the same record
    in HDF5 read whole, never with a traceback."""
    phrase, columns = REFUSED[case]
    h5 = write_h5(tmp_path / "rec.h5", columns(stream_recording))
    store = write_zarr(tmp_path / "rec.zarr", columns(stream_recording))
    whole = run(capsys, ["identify", h5, *BASE])
    for argv in (["identify", store, *BASE], ["batch", store, *BASE]):
        code, errors, _ = run(capsys, argv)
        assert code == 2 and errors == [line.replace(h5, store) for line in whole[1]], errors
        assert phrase in errors[0], errors


@pytest.mark.filterwarnings("ignore:The data type")  # zarr: no V3 spec for <U1
def test_zarr_string_force_and_rate_list_read_as_hdf5(stream_recording, tmp_path, capsys):
    """Items 1 and 11: a string force array is no channel (as HDF5 read whole: missing
    column 'force'); a one-element rate list is one number."""
    columns = _columns(stream_recording, force=np.array(["a"] * 3001))
    store = write_zarr(tmp_path / "strings.zarr", columns)
    h5 = write_h5(tmp_path / "strings.h5", _columns(stream_recording, force=None))
    whole = run(capsys, ["identify", h5, *BASE])
    code, errors, _ = run(capsys, ["identify", store, *BASE])
    assert code == 2 and errors == [line.replace(h5, store) for line in whole[1]], errors
    listed = write_zarr(tmp_path / "listed.zarr", _columns(stream_recording), {"sample_rate": [FS]})
    code, errors, document = run(capsys, ["identify", listed, *BASE])
    assert code == 0 and document["recording"]["sample_rate"]["value"] == FS, errors


def test_zarr_without_a_rate_takes_sample_rate_as_hdf5(stream_recording, tmp_path, capsys):
    """Item 10: no rate attribute: refused naming --sample-rate, which it then takes (as
    the HDF5 record read whole and streamed), and one it disagrees with is refused."""
    columns = _columns(stream_recording)
    store = write_zarr(tmp_path / "rec.zarr", columns, attrs={})
    h5 = write_h5(tmp_path / "rec.h5", columns, attrs={})
    for extra in ([], ["--sample-rate", "1000"]):
        whole = assert_streamed_as_read_whole(capsys, h5, extra)
        code, errors, document = run(capsys, ["identify", store, *BASE, *extra])
        assert code == whole[0] and errors == [e.replace(h5, store) for e in whole[1]], errors
    assert code == 0 and document["recording"]["sample_rate"]["value"] == FS
    code, errors, _ = run(capsys, ["identify", store, *BASE, "--sample-rate", "1000"])
    assert code == 0, errors
    rated = write_zarr(tmp_path / "rated.zarr", columns)
    code, errors, _ = run(capsys, ["identify", rated, *BASE, "--sample-rate", "500"])
    assert code == 2 and "gives 1000 Hz but a sample rate of 500 Hz was stated" in errors[0]


def test_a_stuck_joint_is_not_clipped_streamed_either(tmp_path, capsys):
    """A stick-slip joint still at its displacement peaks (the explorer's fsq2 record,
    0.64 % of its samples on the rails) is accepted streamed as read whole: the streamed
    checks take the clipping rule's measured acceleration too, read in spans; a record
    whose displacement really is clipped is refused alike."""
    from test_io_clipping import _clip, _stick_columns

    columns = {k: v for k, v in _stick_columns().items() if k != "time"}
    rate = {"sample_rate": 2000.0}
    path = write_h5(tmp_path / "stick.h5", columns, attrs=rate)
    argv = ["--mass", "1.2", "--terms", "k1,b1,f_f"]
    whole = run(capsys, ["identify", path, *argv])
    assert whole[0] == 0, whole[1]
    for extra in (["--chunk-size", "700"], ["--chunk-size", "4096"]):
        code, errors, document = run(capsys, ["identify", path, *argv, *extra])
        assert code == 0, (extra, errors)
        assert document["recording"]["warnings"] == whole[2]["recording"]["warnings"], extra
        assert not [w for w in document["warnings"] if "clipped" in w], document["warnings"]
    clipped = {**columns, "displacement": _clip(columns["displacement"], 0.9)}
    path = write_h5(tmp_path / "clipped.h5", clipped, attrs=rate)
    whole = run(capsys, ["identify", path, *argv])
    assert whole[0] == 2 and "clipped" in whole[1][0], whole[1]
    code, errors, _ = run(capsys, ["identify", path, *argv, "--chunk-size", "700"])
    assert (code, errors) == (whole[0], whole[1]), errors
