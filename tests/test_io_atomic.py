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


_HELD_SECTION_SCRIPT = """
import os, signal, sys, threading, time
from forcestate.io.atomic import _hold_signals, _release_signals

held = _hold_signals()
try:
    sender = threading.Thread(target=os.kill, args=(os.getpid(), signal.SIGINT))
    sender.start()
    sender.join()
    # a thread without the block (BLAS keeps some) takes it and Python runs the noting
    # handler at a later bytecode; with none, the kernel keeps it pending until the
    # release: either way nothing may interrupt the section (bytecodes run meanwhile)
    for _ in range(200):
        if held[2]:
            break
        time.sleep(0.001)
except KeyboardInterrupt:
    print("interrupted inside the held section")
    sys.exit(3)
try:
    _release_signals(held)
except KeyboardInterrupt:
    ok = signal.getsignal(signal.SIGINT) is signal.default_int_handler
    print("raised after release" if ok else "raised, but the handler was not restored")
    sys.exit(0 if ok else 4)
print(f"no KeyboardInterrupt after release (noted: {held[2]})")
sys.exit(5)
"""


def test_a_signal_another_thread_takes_during_a_held_section_comes_after_it():
    """With SIGINT blocked in the main thread the kernel hands it to another thread, and
    Python would still raise in the main thread at its next bytecode: the held section
    must run to its end and the KeyboardInterrupt come when it is released.  Run in a
    fresh interpreter, as the CLI always is (the test session's other threads and
    handlers are not the command's)."""
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-c", _HELD_SECTION_SCRIPT], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, (done.returncode, done.stdout, done.stderr)
    assert done.stdout.strip() == "raised after release"
