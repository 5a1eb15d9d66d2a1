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


def _wave(n: int = 200) -> dict:
    wave = np.sin(np.linspace(0.0, 20.0, n))
    return {"force": wave, "displacement": 1e-3 * wave, "acceleration": -wave}


@pytest.mark.parametrize(
    ("role", "change", "message"),
    [
        ("force", lambda v: v + 1j * v, r"is complex \(complex128\)"),
        ("force", lambda v: v + 0j, r"is complex \(complex128\)"),  # cast with a warning before
        ("displacement", lambda v: v > 0, "is boolean"),
        ("acceleration", lambda v: v.astype(str), "array has non-numeric dtype <U32"),
        ("force", lambda v: list(v.astype(str)), "array has non-numeric dtype <U"),
        ("force", lambda v: v * 1e200, r"values up to 1e\+200 overflow .* below 1e\+150"),
        ("displacement", lambda v: v * 1e200, r"values up to 1e\+197 overflow"),
        ("acceleration", lambda v: -v * 1e160, r"values up to 1e\+160 overflow"),
    ],
)
def test_from_arrays_applies_the_readers_rules(role, change, message):
    """Complex arrays were cut to their real part, bools and numeric text converted,
    |values| of 1e200 let through to overflow in the fit (or fail naming no channel)."""
    import warnings

    channels = _wave()
    channels[role] = change(channels[role])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ComplexWarning on the way
        with pytest.raises(InputError, match=message) as info:
            Recording.from_arrays(sample_rate=100.0, **channels)
    assert f"channel '{role}'" in str(info.value) and "\n" not in str(info.value)


def test_from_arrays_takes_the_magnitude_limit_itself_and_ints():
    channels = _wave()
    limit = 1e150 * channels["force"] / np.abs(channels["force"]).max()
    recording = Recording.from_arrays(sample_rate=100.0, **{**channels, "force": limit})
    assert np.abs(recording.force).max() == 1e150
    counts = np.round(1000 * channels["force"]).astype(np.int32)
    recording = Recording.from_arrays(sample_rate=100.0, **{**channels, "force": counts})
    np.testing.assert_array_equal(recording.force, counts.astype(float), err_msg="int force")


@pytest.mark.parametrize(
    ("start", "message"),
    [
        ("abc", "start time 'abc' is not a number"),
        (None, "start time None is not a number"),
        (float("nan"), "start time must be finite, got nan s"),
        (float("inf"), "start time must be finite, got inf s"),
    ],
)
def test_from_arrays_refuses_a_start_time_that_is_not_a_finite_number(start, message):
    with pytest.raises(InputError) as info:
        Recording.from_arrays(sample_rate=100.0, start_time=start, **_wave())
    assert str(info.value) == f"<memory>: {message}"
    assert Recording.from_arrays(sample_rate=100.0, start_time="2.5", **_wave()).start_time == 2.5
