"""Atomic writers leave whole, normally readable files and no temporaries."""

import os
import stat

import pytest

from forcestate.errors import InputError
from forcestate.io.atomic import atomic_write_text, write_json


def test_written_files_have_the_umask_mode_and_no_temporaries(tmp_path):
    path = write_json(tmp_path / "result.json", {"k1": 1.0, "bad": float("nan")})
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask
    assert path.read_text().strip().endswith("}")
    assert '"bad": null' in path.read_text()
    assert [p.name for p in tmp_path.iterdir()] == ["result.json"]


def test_missing_folder_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        atomic_write_text(tmp_path / "nope" / "x.txt", "x")
