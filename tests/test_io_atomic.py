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


def test_a_signal_another_thread_takes_during_a_held_section_comes_after_it():
    """With SIGINT blocked in the main thread the kernel hands it to another thread, and
    Python would still raise in the main thread at its next bytecode: the held section
    must run to its end and the KeyboardInterrupt come when it is released."""
    import os
    import signal
    import threading
    import time

    from forcestate.io.atomic import _hold_signals, _release_signals

    held = _hold_signals()
    reached = False
    try:
        sender = threading.Thread(target=os.kill, args=(os.getpid(), signal.SIGINT))
        sender.start()
        sender.join()
        # the kernel may hand the signal to another thread a little later (other tests
        # leave Dask and BLAS threads behind): wait, within the held section, until it came
        pending = held[2]
        for _ in range(2000):
            if pending:
                break
            time.sleep(0.001)  # bytecodes at which a handler would run
        reached = bool(pending)
    except KeyboardInterrupt:
        _release_signals(held)
        raise AssertionError("the signal interrupted the held section") from None
    with pytest.raises(KeyboardInterrupt):
        _release_signals(held)
    assert reached
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
