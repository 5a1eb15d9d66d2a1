"""Recording validation."""

import numpy as np
import pytest

from forcestate.errors import InputError
from forcestate.recording import Recording, Role, check_sample_rate


def test_from_arrays_and_accessors():
    n = 100
    ramp = np.linspace(-1.0, 1.0, n)
    rec = Recording.from_arrays(sample_rate=50.0, force=ramp, displacement=1e-3 * ramp)
    assert rec.n_samples == n
    assert rec.motion_roles == (Role.DISPLACEMENT,)
    assert rec.acceleration is None
    np.testing.assert_allclose(
        rec.time[-1], (n - 1) / 50.0, rtol=1e-12, atol=0, err_msg="time of the last sample [s]"
    )


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"force": np.ones(100)}, "no motion channel"),
        ({"force": np.ones(100), "displacement": np.ones(99)}, "99 samples"),
        ({"force": np.r_[np.ones(99), np.nan], "displacement": np.ones(100)}, "non-finite"),
        ({"force": np.ones(5), "displacement": np.ones(5)}, "at least 16"),
    ],
)
def test_bad_recordings_raise_one_line_input_errors(kwargs, message):
    with pytest.raises(InputError, match=message) as info:
        Recording.from_arrays(sample_rate=10.0, **kwargs)
    assert "\n" not in str(info.value)


def test_sample_rate_validator():
    assert check_sample_rate("1000") == 1000.0
    for bad in (0, -1, float("nan"), "x"):
        with pytest.raises(InputError):
            check_sample_rate(bad)


@pytest.mark.parametrize(
    ("entry", "bad", "hint"),
    [
        ("identify", {"force": np.ones(100), "displacement": np.ones(100)}, "from_arrays"),
        ("identify", "record.npz", "read_recording"),
        ("estimate_states", (np.ones(100), np.ones(100)), "from_arrays"),
    ],
)
def test_public_entry_points_refuse_a_non_recording_in_one_line(entry, bad, hint):
    """A dict, path or tuple where a Recording belongs: one line naming the call, the type
    and how to build a Recording (it used to be an AttributeError deep in the smoother)."""
    import forcestate

    with pytest.raises(InputError, match=f"{entry} needs a forcestate.Recording") as info:
        getattr(forcestate, entry)(bad)
    assert type(bad).__name__ in str(info.value)
    assert hint in str(info.value)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("dead", ["force", "displacement", "acceleration"])
def test_from_arrays_refuses_a_constant_channel_as_the_file_readers_do(dead):
    """A channel that never changes (a disconnected sensor): the readers' one-line error,
    from the API too (before, a constant displacement reached the smoother and failed as
    "jerk intensity must be finite and positive, got 0.0")."""
    n = 200
    wave = np.sin(np.linspace(0.0, 20.0, n))
    channels = {"force": wave, "displacement": 1e-3 * wave, "acceleration": -wave}
    channels[dead] = np.full(n, 0.25)
    with pytest.raises(InputError, match="is constant") as info:
        Recording.from_arrays(sample_rate=100.0, **channels)
    assert f"channel '{dead}'" in str(info.value) and "\n" not in str(info.value)
