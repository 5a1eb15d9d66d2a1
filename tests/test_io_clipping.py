"""A stuck joint is not a clipped sensor; a displacement, force or acceleration at a rail is.

A stick-slip joint holds its displacement still at the peaks of the motion; the old rule
(flat runs at the extreme values) refused such a record as "clipped" (0.64 % of the
samples at the extremes) and warned on every cleaner friction record.  The rule now asks
whether the body moves while the displacement sits at its extreme (the acceleration), or,
without an acceleration channel, whether separate excursions reach the same rail.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from forcestate import identify, modulated_sine, simulate
from forcestate.cli import main
from forcestate.errors import InputError
from forcestate.io import read_npz, validate
from forcestate.io import validate_kernels as kernels

STICK = ("--mass", "1.2", "--term", "k1=8e4", "--term", "b1=20", "--term", "f_f=30")
STICK_RUN = ("--frequency", "6", "--amplitude", "100", "--cycles", "20")
STICK_RECORD = (*STICK, *STICK_RUN, "--sample-rate", "2000", "--resolution", "2.5e-5")


@functools.lru_cache(maxsize=1)
def _stick_columns() -> dict:
    """The explorer's fsq2 record (simulate's CLI, 6668 samples): a Coulomb joint that
    sticks at its displacement peaks, its channels quantised to 2.5e-5 of full scale."""
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "fsq2.npz"
        assert main(["simulate", *STICK_RECORD, "--out", str(path), "--quiet"]) == 0
        with np.load(path) as data:
            return {name: data[name].copy() for name in data.files}


def stick_record(tmp_path, name="stick.npz", **changes):
    columns = {**_stick_columns(), **changes}
    path = tmp_path / name
    np.savez(path, **{k: v for k, v in columns.items() if v is not None})
    return path


def _clip(values, fraction):
    limit = fraction * np.max(np.abs(values))
    return np.clip(values, -limit, limit)


@functools.lru_cache(maxsize=1)
def _linear_columns() -> dict:
    exc = modulated_sine(5.0, 10.0, 20, 512.0)
    sim = simulate({"k1": 1000.0, "b1": 2.0}, 1.0, exc.force, exc.sample_rate)
    return {
        "time": sim.time,
        "force": sim.force,
        "acceleration": sim.acceleration,
        "displacement": sim.displacement,
    }


def test_stuck_joint_passes_without_a_clipping_warning(tmp_path):
    """Regression: "channel 'displacement': is clipped: 43 samples (0.64 %) sit at the
    extreme values" (exit 2, with --lenient too) for a joint at rest at its peaks."""
    recording = read_npz(stick_record(tmp_path))
    assert not [w for w in recording.warnings if "clipped" in w], recording.warnings
    columns = _stick_columns()
    x, a = columns["displacement"], columns["acceleration"]
    on_rails = (x == x.max()) | (x == x.min())
    assert np.count_nonzero(on_rails) == 43, "the record the old rule refused"
    assert np.count_nonzero(on_rails) > validate.CLIP_ERROR_FRACTION * x.size
    rest = validate.REST_FRACTION * np.std(a)
    assert np.all(np.abs(a[on_rails] - a.mean()) < 0.01 * rest), "at rest on the rails"
    result = identify(recording, mass=1.2, terms="k1,b1,f_f")
    assert not [w for w in result.warnings if "clipped" in w], result.warnings
    np.testing.assert_allclose(
        result.parameters["f_f"].value, 30.0, rtol=0.02, err_msg="friction force [N] of the stick"
    )
    path, out = stick_record(tmp_path, "cli.npz"), tmp_path / "out.json"
    argv = ["identify", str(path), "--mass", "1.2", "--terms", "k1,b1,f_f", "--json", str(out)]
    assert main(argv) == 0


def test_stuck_joint_without_an_acceleration_channel_passes(tmp_path):
    """One excursion holds each extreme (the largest stick): consistent with a stop."""
    recording = read_npz(stick_record(tmp_path, acceleration=None))
    assert not [w for w in recording.warnings if "clipped" in w], recording.warnings


@pytest.mark.parametrize("with_acceleration", [True, False])
def test_clipped_displacement_of_a_stuck_joint_is_still_refused(tmp_path, with_acceleration):
    """At 90 % of its peak the sensor cuts every larger swing: the joint moves on the rail
    (the acceleration shows it) and five excursions each side reach the same value."""
    clipped = _clip(_stick_columns()["displacement"], 0.9)
    changes = {"displacement": clipped} | ({} if with_acceleration else {"acceleration": None})
    path = stick_record(tmp_path, **changes)
    why = "while the acceleration shows the joint moving" if with_acceleration else "excursions"
    with pytest.raises(InputError, match=rf"channel 'displacement': is clipped: .*{why}"):
        read_npz(path)
    out = tmp_path / "out.json"
    argv = ["identify", str(path), "--mass", "1.2", "--terms", "k1,b1,f_f", "--json", str(out)]
    assert main([*argv, "--lenient"]) == 2, "--lenient relaxes only the unit checks"
    assert not out.exists()


@pytest.mark.parametrize(
    ("role", "with_acceleration"),
    [
        ("displacement", True),
        ("displacement", False),
        ("force", True),
        ("force", False),
        ("acceleration", True),
    ],
)
def test_a_sine_clipped_at_90_percent_is_refused_in_any_channel(tmp_path, role, with_acceleration):
    columns = dict(_linear_columns())
    columns[role] = _clip(columns[role], 0.9)
    if not with_acceleration:
        del columns["acceleration"]
    path = tmp_path / "clipped.npz"
    np.savez(path, **columns)
    with pytest.raises(InputError, match=f"channel '{role}': is clipped"):
        read_npz(path)


def _held_sine(hold=60, bias=0.0):
    """x = a modulated sine [m] held still for ``hold`` samples at its largest peak, with
    x'' = -omega^2 x off the hold and 0 on it (plus an accelerometer ``bias``) [m/s^2]."""
    n, omega = 4000, 2.0 * np.pi * 0.01
    k = np.arange(n)
    x = np.sin(np.pi * k / n) * np.sin(omega * k)
    a = -(omega**2) * x
    peak = int(np.argmax(x))
    x[peak : peak + hold] = x[peak]
    a[peak : peak + hold] = 0.0
    return x, a + bias, slice(peak, peak + hold)


def test_check_clipping_tells_a_stop_from_a_rail_by_the_acceleration():
    x, a, hold = _held_sine()
    name = {"source": "x", "channel": "displacement"}
    with pytest.raises(InputError, match="is clipped: 60 samples"):
        validate.check_clipping(x, **name)  # as a force: the old rule, unchanged
    assert validate.check_clipping(x, **name, role="displacement", acceleration=a) == []
    biased = _held_sine(bias=0.3 * np.std(a))[1]
    assert validate.check_clipping(x, **name, role="displacement", acceleration=biased) == []
    moving = -((2.0 * np.pi * 0.01) ** 2) * x  # x'' through the hold: a rail
    with pytest.raises(InputError, match=r"60 samples .* while the acceleration shows"):
        validate.check_clipping(x, **name, role="displacement", acceleration=moving)
    assert validate.check_clipping(x, **name, role="displacement") == [], "one excursion"
    with pytest.raises(ValueError, match="acceleration has shape"):
        validate.check_clipping(x, **name, role="displacement", acceleration=a[1:])
    few = a.copy()
    few[hold.start + 10 : hold.start + 12] = moving[hold.start + 10 : hold.start + 12]
    found = validate.check_clipping(x, **name, role="displacement", acceleration=few)
    assert found == ["x: channel 'displacement' may be clipped (2 samples at its extremes)"]
    few[hold.start + 30] = moving[hold.start + 30]  # alone: no pair of moving samples
    found = validate.check_clipping(x, **name, role="displacement", acceleration=few)
    assert found == ["x: channel 'displacement' may be clipped (3 samples at its extremes)"]
    few[hold.start + 10] = 0.0
    found = validate.check_clipping(x, **name, role="displacement", acceleration=few)
    assert found == [], "isolated moving samples are not a run"


def _reference_excursions(values, low, high, middle):
    counts = []
    for beyond, at in ((values > middle, values >= high), (values < middle, values <= low)):
        starts = beyond & ~np.concatenate(([False], beyond[:-1]))
        number = np.cumsum(starts)
        counts.append(np.unique(number[at]).size)
    return tuple(counts)


def _reference_moving(values, low, high, motion, centre, level):
    moving = np.abs(motion - centre) > level
    counts = []
    for at in (values >= high, values <= low):
        flags = at & moving
        counts.append(int(flags.sum()) if (flags[1:] & flags[:-1]).any() else 0)
    return tuple(counts)


LENGTHS = (1, 2, 3, kernels.BLOCK - 1, kernels.BLOCK + 1, 3 * kernels.BLOCK + 17)


@pytest.mark.parametrize("n", LENGTHS)
def test_rail_passes_equal_whole_array_numpy_across_block_ends(n):
    rng = np.random.default_rng(n)
    values = np.round(4.0 * np.sin(np.arange(n) * 0.003) + 0.3 * rng.standard_normal(n)) / 4.0
    motion = rng.standard_normal(n)
    if n > kernels.BLOCK:
        edge = kernels.BLOCK
        values[edge - 3 : edge + 3] = values.max()  # an excursion on the rail over a boundary
        values[edge - 200 : edge - 3] = np.maximum(values[edge - 200 : edge - 3], 0.1)
        motion[edge - 1 : edge + 1] = 5.0  # a moving pair split by the boundary
    for low, high in [(values.min(), values.max()), (-0.5, 0.5), (-9.0, 9.0)]:
        middle = 0.5 * (low + high)
        got = kernels.rail_excursions(values, low, high, middle)
        assert got == _reference_excursions(values, low, high, middle), (n, low, high)
        for level in (0.5, 2.0):
            got = kernels.moving_rail_samples(values, low, high, motion, 0.1, level)
            assert got == _reference_moving(values, low, high, motion, 0.1, level), (n, level)
    if n > kernels.BLOCK:
        high = values.max()
        assert kernels.moving_rail_samples(values, values.min(), high, motion, 0.0, 4.0)[0] >= 2
