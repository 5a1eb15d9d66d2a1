"""SIGINT and SIGTERM mid-run: exit 130 / 143, one line, no traceback, nothing written.

The signal is sent once the first output is staged (its hidden temporary file appears),
so the run is interrupted with some outputs written under temporary names and the
figures still being drawn; an earlier result of the same name must stay intact.
"""

from __future__ import annotations

import glob
import signal
import subprocess
import sys
import time

import pytest

from safety_support import snapshot, write_csv


@pytest.mark.parametrize(
    ("signum", "code", "word"), [(signal.SIGINT, 130, "SIGINT"), (signal.SIGTERM, 143, "SIGTERM")]
)
def test_interrupted_identify_writes_nothing(tmp_path, signum, code, word):
    data = write_csv(tmp_path / "rec.csv")
    (tmp_path / "r.json").write_text("an earlier result")
    before = snapshot(tmp_path)
    argv = [
        sys.executable,
        "-m",
        "forcestate.cli",
        "identify",
        str(data),
        "--mass",
        "1",
        "--terms",
        "k1,b1",
        "--json",
        str(tmp_path / "r.json"),
        "--report",
        str(tmp_path / "rep.html"),
        "--plots",
        str(tmp_path / "plots"),
        "--quiet",
    ]
    process = subprocess.Popen(
        argv,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 240
    staged = str(tmp_path / ".r.json.*.tmp")
    while not glob.glob(staged) and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert process.poll() is None, f"the run ended before it could be interrupted\n{process.stderr}"
    assert glob.glob(staged), "no staged output appeared"
    process.send_signal(signum)
    _, err = process.communicate(timeout=120)
    assert process.returncode == code, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert word in err and "no output written" in err
    after = snapshot(tmp_path)
    changed = sorted(set(after.items()) ^ set(before.items()))
    assert after == before, f"an interrupted run changed its folder: {changed}\n{err}"
