"""The output transaction, special targets, the bounded reader, warnings and the fixes
of issue 16 that need more than an exit code to check."""

from __future__ import annotations

import json
import os
import stat

import numpy as np
import pytest

from forcestate.errors import InputError
from forcestate.io.atomic import (
    OutputTransaction,
    atomic_write_text,
    check_output_path,
    ensure_folder,
)
from forcestate.io.files import check_input_file, read_json_file, read_toml_file
from safety_support import B1, K1, assert_clean, columns, run_cli, snapshot, write_csv


def _device(path):
    try:
        os.mknod(path, 0o600 | stat.S_IFCHR, os.makedev(1, 3))
    except (PermissionError, OSError):
        pytest.skip("creating a character device is not permitted here")


def test_transaction_writes_nothing_until_commit_and_all_at_commit(tmp_path):
    (tmp_path / "a.json").write_text("earlier")
    with OutputTransaction({"--json": tmp_path / "a.json"}, {"--plots": tmp_path / "figs"}):
        atomic_write_text(tmp_path / "a.json", "new")
        ensure_folder(tmp_path / "figs")
        atomic_write_text(tmp_path / "figs" / "x.png", "png")
        assert (tmp_path / "a.json").read_text() == "earlier", "visible before the commit"
        assert not (tmp_path / "figs").exists(), "the folder is made at commit"
    assert (tmp_path / "a.json").read_text() == "new"
    assert (tmp_path / "figs" / "x.png").read_text() == "png"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "figs"], "temporaries left"


@pytest.mark.parametrize("failure", [InputError("late"), KeyboardInterrupt(), SystemExit(3)])
def test_failed_transaction_leaves_the_folder_as_it_was(tmp_path, failure):
    (tmp_path / "a.json").write_text("earlier")
    before = snapshot(tmp_path)
    with pytest.raises(type(failure)):
        with OutputTransaction({"--json": tmp_path / "a.json"}, {"--plots": tmp_path / "figs"}):
            atomic_write_text(tmp_path / "a.json", "new")
            ensure_folder(tmp_path / "figs")
            atomic_write_text(tmp_path / "figs" / "x.png", "png")
            atomic_write_text(tmp_path / "b.csv", "b")
            raise failure
    assert snapshot(tmp_path) == before


def test_special_targets_are_refused_and_left_alone(tmp_path):
    os.mkfifo(tmp_path / "fifo")
    os.symlink(tmp_path / "fifo", tmp_path / "to_fifo")
    os.symlink(tmp_path / "nowhere", tmp_path / "dangling")
    for name, words in (
        ("fifo", "not a regular file"),
        ("to_fifo", "not a regular file"),
        ("dangling", "dangling"),
    ):
        with pytest.raises(InputError, match=words):
            check_output_path(tmp_path / name, what="--json")
        with pytest.raises(InputError, match=words):
            atomic_write_text(tmp_path / name, "x")
    assert stat.S_ISFIFO(os.stat(tmp_path / "fifo").st_mode), "the FIFO was replaced"
    _device(tmp_path / "dev")
    with pytest.raises(InputError, match="not a regular file"):
        atomic_write_text(tmp_path / "dev", "x")
    assert stat.S_ISCHR(os.lstat(tmp_path / "dev").st_mode), "the device node was replaced"


def test_link_to_a_regular_file_is_written_through(tmp_path):
    (tmp_path / "target.json").write_text("old")
    os.symlink(tmp_path / "target.json", tmp_path / "latest.json")
    atomic_write_text(tmp_path / "latest.json", "new")
    assert (tmp_path / "latest.json").is_symlink(), "the link was replaced by a file"
    assert (tmp_path / "target.json").read_text() == "new"


def test_dash_is_standard_output(capsys):
    atomic_write_text("-", "hello\n")
    assert capsys.readouterr().out == "hello\n"


def test_bounded_reader_refuses_special_and_oversized_files(tmp_path):
    os.mkfifo(tmp_path / "fifo")
    with pytest.raises(InputError, match="not a regular file"):
        check_input_file(tmp_path / "fifo", what="model")
    (tmp_path / "big.json").write_bytes(b"[" + b"0," * 600 + b"0]")
    with pytest.raises(InputError, match="larger than"):
        read_json_file(tmp_path / "big.json", limit=1000)
    assert len(read_json_file(tmp_path / "big.json", limit=2000)) == 601
    (tmp_path / "m.toml").write_text("[force]\nchannel = 'F'\n")
    assert read_toml_file(tmp_path / "m.toml") == {"force": {"channel": "F"}}
    with pytest.raises(InputError, match=str(tmp_path / "m.toml")):
        read_toml_file(tmp_path / "m.toml", limit=4)


def _identify(tmp_path, *extra):
    path = write_csv(tmp_path / "rec.csv")
    out = tmp_path / f"r{len(list(tmp_path.iterdir()))}.json"
    argv = ["identify", path, "--mass", "1", "--terms", "k1,b1", "--estimator", "observer"]
    code, _, err, numeric = run_cli([*argv, *extra, "--json", out, "--quiet"])
    assert_clean(code, err, numeric, where=str(extra))
    assert code == 0, err
    return json.loads(out.read_text()), err


def test_channel_option_overrides_the_map_sign_field_by_field(tmp_path):
    (tmp_path / "map.toml").write_text('[force]\nchannel = "force"\nsign = -1\n')
    plain, _ = _identify(tmp_path)
    flipped, err = _identify(tmp_path, "--channel-map", tmp_path / "map.toml")
    restored, _ = _identify(
        tmp_path, "--channel-map", tmp_path / "map.toml", "--channel", "force=,sign=1"
    )
    k1 = {
        name: r["parameters"]["k1"]["value"]
        for name, r in (("plain", plain), ("flipped", flipped), ("restored", restored))
    }
    np.testing.assert_allclose(k1["plain"], K1, rtol=1e-3, atol=0, err_msg="k1 [N/m], no map")
    np.testing.assert_allclose(
        k1["restored"],
        k1["plain"],
        rtol=1e-12,
        atol=0,
        err_msg="--channel force=,sign=1 must undo the map's sign",
    )
    b1 = {
        "plain": plain["parameters"]["b1"]["value"],
        "flipped": flipped["parameters"]["b1"]["value"],
    }
    assert b1["plain"] > 0 > b1["flipped"], f"the map's sign = -1 must flip the damping: {b1}"
    assert "implausible for a passive joint" in " ".join(flipped["warnings"]), err


def test_a_negative_sensitivity_warns_of_negative_stiffness_and_damping(tmp_path):
    result, _ = _identify(tmp_path, "--channel", "force=force,sign=-1")
    assert result["parameters"]["b1"]["value"] < 0
    assert any("b1 = " in w and "passive joint" in w for w in result["warnings"])
    path = tmp_path / "rec.csv"
    code, out, err, _ = run_cli(
        [
            "identify",
            path,
            "--mass",
            "1",
            "--terms",
            "k1,b1",
            "--estimator",
            "observer",
            "--channel",
            "force=force,sign=-1",
        ]
    )
    assert code == 0 and "implausible for a passive joint" in out, out + err


def test_warnings_for_one_memory_record_a_record_twice_and_a_wrong_extension(tmp_path):
    path = write_csv(tmp_path / "rec.csv")
    os.symlink(path, tmp_path / "twin.csv")
    runs = {
        "a single record": ["memory", path, "--mass", "1", "--estimator", "observer"],
        "counted twice": [
            "batch",
            path,
            tmp_path / "twin.csv",
            "--mass",
            "1",
            "--terms",
            "k1,b1",
            "--estimator",
            "observer",
        ],
        "is not CSV": [
            "simulate",
            "--mass",
            "1",
            "--term",
            "k1=4000",
            "--frequency",
            "10",
            "--amplitude",
            "10",
            "--cycles",
            "6",
            "--out",
            tmp_path / "s.json",
        ],
        "is not JSON": ["plan", "--mass", "1", "--stiffness", "4000", "--json", tmp_path / "p.txt"],
    }
    for words, argv in runs.items():
        code, _, err, numeric = run_cli([*argv, "--quiet"])
        assert_clean(code, err, numeric, where=words)
        assert code == 0 and words in err and "forcestate: warning:" in err, err


def test_simulate_writes_hdf5_that_identify_reads(tmp_path):
    argv = [
        "simulate",
        "--mass",
        "1",
        "--term",
        f"k1={K1}",
        "--term",
        f"b1={B1}",
        "--frequency",
        "10",
        "--amplitude",
        "10",
        "--cycles",
        "12",
        "--sample-rate",
        "400",
        "--out",
        tmp_path / "s.h5",
        "--quiet",
    ]
    assert run_cli(argv)[0] == 0
    assert (tmp_path / "s.h5").read_bytes()[:8] == b"\x89HDF\r\n\x1a\n", "not an HDF5 file"
    code, _, err, _ = run_cli(
        [
            "identify",
            tmp_path / "s.h5",
            "--mass",
            "1",
            "--terms",
            "k1,b1",
            "--estimator",
            "observer",
            "--json",
            tmp_path / "r.json",
            "--quiet",
        ]
    )
    assert code == 0, err
    k1 = json.loads((tmp_path / "r.json").read_text())["parameters"]["k1"]["value"]
    np.testing.assert_allclose(k1, K1, rtol=1e-3, atol=0, err_msg="k1 [N/m] from the .h5")


def test_simulate_input_reads_what_identify_reads(tmp_path):
    from forcestate.freerun import read_force_file
    from forcestate.io import read_recording

    cols = columns()
    path = write_csv(
        tmp_path / "f.csv",
        {**cols, "force": cols["force"] / 1e3},
        header=["time [s]", "force [kN]", "acceleration", "displacement"],
        encoding="utf-8-sig",
    )
    force, rate, displacement = read_force_file(path)
    recording = read_recording(path)
    np.testing.assert_allclose(force, recording.force, rtol=0, atol=0, err_msg="force [N]")
    np.testing.assert_allclose(force, cols["force"], rtol=1e-12, atol=1e-12, err_msg="kN -> N")
    np.testing.assert_allclose(rate, recording.sample_rate, rtol=1e-12, atol=0, err_msg="fs")
    np.testing.assert_allclose(
        displacement, recording.displacement, rtol=0, atol=0, err_msg="displacement [m]"
    )


def test_help_shows_every_range():
    from forcestate.cli import build_parser

    parser = build_parser()
    sub = parser._subparsers._group_actions[0].choices
    text = sub["identify"].format_help()
    assert "allowed: >= 2 and <= 1000" in " ".join(text.split())
    assert "allowed: > 0" in " ".join(sub["simulate"].format_help().split())
    assert "allowed: > 0 and < 1" in " ".join(sub["memory"].format_help().split())


def test_a_write_that_fails_names_the_path_given_not_the_temporary(tmp_path, monkeypatch):
    import tempfile

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied", str(tmp_path / ".r.json.abc.tmp"))

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    with pytest.raises(InputError) as caught:
        atomic_write_text(tmp_path / "r.json", "x")
    assert str(tmp_path / "r.json") in str(caught.value) and ".tmp" not in str(caught.value)
    assert "Permission denied" in str(caught.value)


def test_streamed_identification_also_warns_of_negative_damping(tmp_path):
    result, _ = _identify(tmp_path, "--channel", "force=force,sign=-1", "--chunk-size", "200")
    assert any("b1 = " in w and "passive joint" in w for w in result["warnings"])


def test_a_link_to_an_open_file_descriptor_is_refused(tmp_path):
    with open(tmp_path / "open.txt", "w") as stream:
        os.symlink(f"/proc/self/fd/{stream.fileno()}", tmp_path / "fd.json")
        with pytest.raises(InputError, match="open file descriptor"):
            atomic_write_text(tmp_path / "fd.json", "x")
        with pytest.raises(InputError, match="open file descriptor"):
            check_output_path(f"/proc/self/fd/{stream.fileno()}", what="--json")
    assert (tmp_path / "open.txt").read_text() == "" and (tmp_path / "fd.json").is_symlink()


def test_joint_identify_warns_of_a_record_named_twice(tmp_path):
    path = write_csv(tmp_path / "rec.csv")
    os.symlink(path, tmp_path / "twin.csv")
    argv = ["identify", path, tmp_path / "twin.csv", "--mass", "1", "--terms", "k1,b1"]
    code, _, err, numeric = run_cli([*argv, "--estimator", "observer", "--quiet"])
    assert_clean(code, err, numeric, where="identify twice")
    assert code == 0, err
    assert f"forcestate: warning: identify: {tmp_path / 'twin.csv'} is the same record" in err, err
