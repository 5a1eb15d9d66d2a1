"""Checks of raw lab data: errors for broken data, warnings for suspicious data.

Each check is a pure function on numpy arrays.  Errors raise
:class:`~forcestate.errors.InputError` with one line naming the file, the channel and
the problem; warnings are returned as strings and end up in ``Recording.warnings``.
"""

from __future__ import annotations

import math

import numpy as np

from forcestate.errors import InputError
from forcestate.signals import median

TIME_JITTER_ERROR = 0.25  # deviation from a uniform grid, fraction of a step, that is an error
TIME_JITTER_WARN = 0.01  # ... and that is worth a warning
MIN_CYCLES = 2.0  # fewer excitation cycles than this cannot fill a force-state map
FEW_CYCLES = 5.0
CLIP_ERROR_FRACTION = 0.005  # samples stuck at the rails, fraction of the record
REST_FRACTION = 0.5  # |x'' - mean| below this fraction of its RMS: the joint is at rest
DISPLACEMENT_LIMITS = (1e-10, 1.0)  # plausible peak |x| of a joint [m]
ACCELERATION_LIMITS = (1e-6, 1e5)  # plausible peak |x''| [m/s^2]
KINEMATIC_ERROR = 4.0  # x'' and d^2x/dt^2 disagree by more than this factor: wrong units
KINEMATIC_WARN = 1.5
KINEMATIC_SAMPLES = 1 << 18  # the units check compares at most this many samples


def _list_samples(indices: np.ndarray, limit: int = 5) -> str:
    shown = ", ".join(str(int(i)) for i in indices[:limit])
    return shown + (", ..." if indices.size > limit else "")


MAX_MAGNITUDE = 1e150  # squares and products of larger values overflow float64
NUMERIC_KINDS = "biuf"  # numpy dtype kinds a reader takes as numbers (bool as 0/1)


def too_large(peak: float, *, source: str | None, channel: str) -> InputError:
    """The error for a channel whose largest |value| ``peak`` exceeds ``MAX_MAGNITUDE``."""
    return InputError(
        f"values up to {peak:.3g} overflow double-precision sums of squares "
        f"(|value| must stay below {MAX_MAGNITUDE:.0e}); a wrong unit or scale?",
        source=source,
        channel=channel,
    )


def finite_values(values, *, source: str, channel: str) -> np.ndarray:
    """``values`` as a 1-D float array; NaN/inf are an error saying how many and where."""
    return finite_extremes(values, source=source, channel=channel)[0]


def finite_extremes(values, *, source: str, channel: str) -> tuple:
    """(``values`` as a 1-D float array, its (min, max)) as :func:`finite_values` checks
    them: the extremes come from that check, for the checks that need them next.

    An array of another dtype than numbers (text, dates, complex) is refused as it is,
    before any conversion (numeric text would otherwise be parsed, complex cut to its
    real part).
    """
    dtype = getattr(values, "dtype", None)
    if getattr(dtype, "kind", "f") not in NUMERIC_KINDS + "O":
        raise InputError(f"array has non-numeric dtype {dtype}", source=source, channel=channel)
    try:
        array = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise InputError("contains non-numeric values", source=source, channel=channel) from None
    if array.ndim != 1:
        array = np.squeeze(array)
        if array.ndim != 1:
            raise InputError(
                f"must be one-dimensional, got shape {np.shape(values)}",
                source=source,
                channel=channel,
            )
    low, high = _extremes(array)
    if np.isfinite(low) and np.isfinite(high):  # min and max propagate NaN and inf
        peak = max(abs(low), abs(high))
        if peak <= MAX_MAGNITUDE:
            return array, (low, high)
    nan = np.isnan(array)
    inf = np.isinf(array)
    where = np.flatnonzero(nan | inf)
    peak = max(abs(low), abs(high))  # of finite values when ``where`` is empty
    check_value_counts(
        array.size, int(nan.sum()), int(inf.sum()), where, peak, source=source, channel=channel
    )
    return array, (low, high)  # empty: NaN extremes, refused by the checks that need them


def check_value_counts(
    size: int, nan: int, inf: int, where, peak: float, *, source: str, channel: str
) -> None:
    """The refusal of :func:`finite_values` from a channel's counts, wherever they come from
    (a record read whole, or one read in spans by :mod:`forcestate.stream.checks`).

    Parameters
    ----------
    size : int
        Values in the channel.
    nan, inf : int
        How many are NaN / infinite.
    where : ndarray of int
        The first positions of those (at least 6 of them when there are more than 5).
    peak : float
        The largest |value| when every value is finite (in the channel's unit).

    Raises
    ------
    InputError
        Non-finite values (how many and where), or a peak over ``MAX_MAGNITUDE``.
    """
    if not (nan or inf):
        if size and peak > MAX_MAGNITUDE:
            raise too_large(peak, source=source, channel=channel)
        return
    raise InputError(
        f"{nan + inf} non-finite value(s) ({nan} NaN, {inf} inf) of {size}, "
        f"at sample(s) {_list_samples(np.asarray(where))} (counting from 0)",
        source=source,
        channel=channel,
    )


def float_column(values):
    """``values`` as a C-contiguous float array, or as it is when it is a column read in
    spans (``read_in_spans``: :class:`forcestate.stream.checks.SpanColumn`): the blocked
    passes of the checks slice it as they go, so a streamed record is checked whole
    without being held."""
    if getattr(values, "read_in_spans", False):
        return values
    return np.ascontiguousarray(values, dtype=float)


def _extremes(values: np.ndarray) -> tuple:
    """(min, max) of an array as floats, NaN for an empty one (no temporaries)."""
    if values.size == 0:
        return float("nan"), float("nan")
    return float(values.min()), float(values.max())


MEDIAN_STEPS = 1 << 20  # the median step is taken over at most this many steps


def _median_step(time: np.ndarray) -> float:
    """Median of the time steps [s]: of all of them up to 2^20, else of 16 spread blocks."""
    n = time.size
    if n - 1 <= MEDIAN_STEPS:
        return median(np.diff(time), overwrite=True)
    length = MEDIAN_STEPS // 16
    starts = np.linspace(0, n - length - 1, 16).astype(np.int64)
    steps = np.concatenate([np.diff(time[s : s + length + 1]) for s in starts])
    return median(steps, overwrite=True)


def _checked_steps(time: np.ndarray, *, source: str, channel: str) -> tuple:
    """(step [s], start [s]) of the least-squares line time ~ start + step * index, after
    checking that the times increase and that no step is a whole number (2, 3...) of
    median steps (a missing sample lands on the grid; jitter does not).

    One blocked pass over the steps (:func:`~forcestate.io.validate_kernels.time_steps`);
    the sums over the index in the line's normal equations are closed-form.
    """
    from forcestate.io.validate_kernels import time_steps

    time = float_column(time)
    bad, gaps, first, ratio, total, weighted = time_steps(time, _median_step(time))
    if bad >= 0:
        raise InputError(
            f"time is not increasing at sample {bad} "
            f"({time[bad - 1]:.9g} s then {time[bad]:.9g} s)",
            source=source,
            channel=channel,
        )
    if gaps:
        raise InputError(
            f"time has {gaps} gap(s), the first after sample {first} "
            f"({ratio:.3g} steps long); samples are missing",
            source=source,
            channel=channel,
        )
    n = time.size
    centre, mean = 0.5 * (n - 1), total / n
    # sum_i (i - centre) (t_i - mean) = sum_i i t_i - centre n mean; sum_i (i - centre)^2:
    spread = n * (n * n - 1.0) / 12.0
    step = (weighted - centre * n * mean) / spread
    return step, float(time[0]) + mean - step * centre


def time_base(time: np.ndarray, *, source: str, channel: str = "time") -> tuple:
    """Sample rate [Hz], start time [s] and warnings of a time column [s].

    The rate comes from a least-squares line through the times, so times printed with
    few digits still give an accurate rate (in closed form over the sample index, O(n):
    one blocked pass for the steps and the line's sums, one for the deviation from it).
    """
    from forcestate.io.validate_kernels import worst_deviation

    if time.size < 2:
        raise InputError("the time column has fewer than 2 samples", source=source, channel=channel)
    time = float_column(time)
    step, start = _checked_steps(time, source=source, channel=channel)
    worst, where = worst_deviation(time, step, start)
    worst /= step
    if worst > TIME_JITTER_ERROR:
        raise InputError(
            f"time is not uniformly sampled: sample {where} is "
            f"{worst:.2f} steps off a uniform grid of {step:.6g} s",
            source=source,
            channel=channel,
        )
    warnings = []
    if worst > TIME_JITTER_WARN:
        warnings.append(
            f"{source}: time jitters by up to {100 * worst:.1f} % of a step; "
            f"treated as uniform at {1.0 / step:.6g} Hz"
        )
    return 1.0 / step, float(time[0]), warnings


def check_not_constant(
    values: np.ndarray, *, source: str, channel: str, extremes: tuple | None = None
) -> None:
    """A channel that does not change carries no information: an error.

    ``extremes``: the channel's (min, max) when already known (else computed).
    """
    low, high = _extremes(values) if extremes is None else extremes
    spread, level = high - low, max(abs(low), abs(high))
    if spread == 0.0 or spread <= 1e-12 * level:
        raise InputError(
            f"is constant ({values[0]:.6g}); is the sensor connected?",
            source=source,
            channel=channel,
        )


def check_clipping(
    values: np.ndarray,
    *,
    source: str,
    channel: str,
    extremes: tuple | None = None,
    role: str | None = None,
    acceleration: np.ndarray | None = None,
) -> list:
    """Samples stuck at the extreme values in flat runs mean a saturated sensor.

    Returns warnings for a few such samples; raises when more than
    ``CLIP_ERROR_FRACTION`` of the record is at the rails.  A rail is the channel's
    minimum or maximum (within 1e-9 of its range); its samples count when two
    neighbouring samples both sit on it.

    A displacement (``role="displacement"``) may sit still at its extreme without a
    saturated sensor: a stuck joint (stick-slip friction) holds it at the level where it
    stopped, for as long as the force stays below the breakaway force.  The force keeps
    changing through a stop as it does through a clipped plateau, so only the motion
    tells the two apart, and the velocity is zero at a turning point either way; the
    acceleration is not.  So a displacement's rail samples count only where the body is
    seen moving:

    - with the measured ``acceleration`` (the same samples) [m/s^2]: the rail samples
      where |x'' - mean(x'')| exceeds ``REST_FRACTION`` of the RMS of x'' about its
      mean, kept when two neighbouring samples are both on the rail and both moving.  A
      clipped plateau hides a turning point, where the acceleration of an oscillation is
      near its largest; a stop has x'' = 0 (the mean removes an accelerometer's bias).
      Samples where the reading sits on the top quantisation step while the joint
      creeps into its stop count too, as they did before: a few give a warning.
    - without one: all of a rail's samples, when two or more separate excursions of
      the displacement beyond its mid-range reach that rail.  A stuck joint stops at a
      level that differs from stick to stick (as the peaks of a modulated excitation
      differ), so it holds the extreme on one excursion; a sensor at its rail returns
      the same value on every excursion beyond it.  A rail reached once is not counted:
      without an acceleration it cannot be told from a stop (and a rail that cuts more
      than a sliver off the largest swing cuts the neighbouring swings too).  A stop at
      the same level on every cycle (constant-amplitude forcing, noise-free data) is
      then taken for a rail.

    A refusal stays one whatever ``strict`` elsewhere (``--lenient`` relaxes only the
    magnitudes that suggest a wrong unit).

    Parameters
    ----------
    values : ndarray, shape (n_samples,)
        The channel's SI data.
    source, channel : str
        The file and the channel's name, for the messages.
    extremes : tuple of float, optional
        The channel's (min, max) when already known (else computed).
    role : str, optional
        The channel's role (a :class:`~forcestate.recording.Role` or its value); only
        ``"displacement"`` changes the rule.
    acceleration : ndarray, shape (n_samples,), optional
        With a displacement: the measured acceleration of the same samples [m/s^2]
        (not one derived from the displacement, which would be still where it is).

    Returns
    -------
    list of str
        One warning when some samples count but no more than ``CLIP_ERROR_FRACTION``.

    Raises
    ------
    InputError
        More than ``CLIP_ERROR_FRACTION`` of the samples (and at least 4) count.
    """
    from forcestate.io.validate_kernels import rail_samples

    low, high = _extremes(values) if extremes is None else extremes
    tolerance = 1e-9 * (high - low)
    # |x - rail| <= tolerance, one comparison each (every sample lies between the rails); a
    # rail counts when two neighbours both sit on it
    values = float_column(values)
    rails = (low + tolerance, high - tolerance)
    stuck = rail_samples(values, *rails)
    why = ""
    if sum(stuck) and role == "displacement":
        stuck, why = _displacement_rails(values, rails, stuck, acceleration)
    stuck = sum(stuck)
    if stuck == 0:
        return []
    fraction = stuck / values.size
    if fraction > CLIP_ERROR_FRACTION and stuck >= 4:
        raise InputError(
            f"is clipped: {stuck} samples ({100 * fraction:.2g} %) sit at the extreme values "
            f"{low:.6g} / {high:.6g}{why}; the sensor or its range saturated",
            source=source,
            channel=channel,
        )
    return [f"{source}: channel '{channel}' may be clipped ({stuck} samples at its extremes)"]


def _displacement_rails(values, rails, stuck, acceleration) -> tuple:
    """((upper, lower) rail samples of a displacement that count, the reason for the
    message) by :func:`check_clipping`'s rule; ``stuck`` the (upper, lower) flat-run
    counts of :func:`~forcestate.io.validate_kernels.rail_samples`."""
    from forcestate.io.validate_kernels import moving_rail_samples, rail_excursions

    low, high = rails
    if acceleration is None:
        reached = rail_excursions(values, low, high, 0.5 * (low + high))
        counted = tuple(
            count if visits >= 2 else 0 for count, visits in zip(stuck, reached, strict=True)
        )
        return counted, " on separate excursions"
    acceleration = float_column(acceleration)
    if acceleration.shape != values.shape:
        raise ValueError(
            f"acceleration has shape {acceleration.shape}, the displacement {values.shape}"
        )
    mean, rms = _mean_and_rms(acceleration, _extremes(acceleration))
    counted = moving_rail_samples(values, low, high, acceleration, mean, REST_FRACTION * rms)
    return counted, " while the acceleration shows the joint moving"


def _mean_and_rms(values: np.ndarray, extremes: tuple) -> tuple:
    """(mean, RMS about the mean) of a non-empty contiguous float array whose (min, max)
    are ``extremes``, in its unit; the RMS is 0.0 for a constant array.

    The squares are summed scaled by the power of two that brings the range near 1
    (exactly, so the RMS of ordinary values is the same bit for bit, and a force of
    1e-200 N does not underflow to 0).
    """
    from forcestate.io.validate_kernels import centred_squares

    low, high = extremes
    mean = float(np.mean(values))
    if not high > low:
        return mean, 0.0
    scale = math.ldexp(1.0, -math.frexp(high - low)[1])  # 1 for an infinite range
    return mean, float(np.sqrt(centred_squares(values, mean, scale) / values.size)) / scale


def count_cycles(values: np.ndarray, extremes: tuple | None = None) -> float:
    """Excitation cycles: zero crossings of the mean-removed signal, with hysteresis.

    A crossing is a change of side between consecutive samples more than a tenth of the
    RMS from the mean; blocked passes, no temporaries the size of the record.  The count
    does not depend on the unit: the squares of the RMS are summed scaled by the power of
    two that brings the range near 1 (exactly, so the RMS of ordinary values is the same
    bit for bit, and a force of 1e-200 N does not underflow to no cycles).  ``extremes``:
    the (min, max) when known (the reader's), else found here.
    """
    from forcestate.io.validate_kernels import sign_changes

    values = float_column(values)
    low, high = _extremes(values) if extremes is None else extremes
    if not high > low:  # constant (or empty, NaN): no crossings
        return 0.0
    mean, rms = _mean_and_rms(values, (low, high))
    level = 0.1 * rms
    if level == 0.0:
        return 0.0
    changes, seen = sign_changes(values, mean, level)
    if seen < 2:
        return 0.0
    return float(changes) / 2.0


def check_cycles(
    force: np.ndarray, *, source: str, channel: str, extremes: tuple | None = None
) -> list:
    """Too few excitation cycles cannot fill a force-state map (``extremes``: the force's
    (min, max) when known, as for :func:`check_clipping`)."""
    cycles = count_cycles(force, extremes)
    if cycles < MIN_CYCLES:
        raise InputError(
            f"only {cycles:g} excitation cycle(s); the force-state map needs at least "
            f"{MIN_CYCLES:g} (and ideally tens)",
            source=source,
            channel=channel,
        )
    if cycles < FEW_CYCLES:
        return [f"{source}: only {cycles:g} excitation cycles; the map will be sparse"]
    return []


def _magnitude(values, limits, what, unit, hint, *, source, channel, strict, extremes) -> list:
    peak = max(abs(v) for v in (_extremes(values) if extremes is None else extremes))
    low, high = limits
    if low <= peak <= high:
        return []
    side = "large" if peak > high else "small"
    message = (
        f"peak {what} {peak:.3g} {unit} is implausibly {side} for a joint; wrong unit? ({hint})"
    )
    if strict:
        raise InputError(message, source=source, channel=channel)
    return [f"{source}: channel '{channel}': {message}"]


def check_magnitudes(
    channels: dict, *, source: str, strict: bool = True, extremes: dict | None = None
) -> list:
    """Displacement and acceleration magnitudes that suggest a wrong unit.

    Parameters
    ----------
    channels : dict of str to (name, ndarray)
        SI data by role name.
    extremes : dict of str to (float, float), optional
        (min, max) of the data by role name, where already known.
    """
    extremes = extremes or {}
    warnings = []
    if "displacement" in channels:
        name, values = channels["displacement"]
        warnings += _magnitude(
            values,
            DISPLACEMENT_LIMITS,
            "displacement",
            "m",
            "state it, e.g. --channel displacement=NAME:mm",
            source=source,
            channel=name,
            strict=strict,
            extremes=extremes.get("displacement"),
        )
    if "acceleration" in channels:
        name, values = channels["acceleration"]
        warnings += _magnitude(
            values,
            ACCELERATION_LIMITS,
            "acceleration",
            "m/s^2",
            "state it, e.g. --channel acceleration=NAME:g",
            source=source,
            channel=name,
            strict=strict,
            extremes=extremes.get("acceleration"),
        )
    return warnings


def kinematic_ratio(displacement, acceleration, sample_rate: float) -> tuple:
    """How x'' compares with d^2x/dt^2 in the band where x has its power.

    Returns (ratio, correlation): ratio = |A| / ((2 pi f)^2 |X|) summed over the strong
    bins (1 when the units agree); correlation = -Re(A X*) / (|A| |X|) (+1 when the
    signs agree, -1 when one channel is inverted).  At most the middle
    ``KINEMATIC_SAMPLES`` samples are compared, so the cost is bounded.
    """
    start = max(0, (displacement.size - KINEMATIC_SAMPLES) // 2)
    displacement = displacement[start : start + KINEMATIC_SAMPLES]
    acceleration = acceleration[start : start + KINEMATIC_SAMPLES]
    window = np.hanning(displacement.size)
    spectrum_x = np.fft.rfft((displacement - displacement.mean()) * window)
    spectrum_a = np.fft.rfft((acceleration - acceleration.mean()) * window)
    omega = 2.0 * np.pi * np.fft.rfftfreq(displacement.size, 1.0 / sample_rate)
    power = np.abs(spectrum_x)
    power[0] = 0.0
    strong = power >= 0.1 * power.max() if power.max() > 0 else np.zeros_like(power, bool)
    if not strong.any():
        return 1.0, 1.0
    derived = omega[strong] ** 2 * power[strong]
    ratio = float(np.sum(np.abs(spectrum_a[strong])) / np.sum(derived))
    cross = -np.sum((spectrum_a[strong] * np.conj(spectrum_x[strong])).real * omega[strong] ** 2)
    norm = np.sum(np.abs(spectrum_a[strong]) * derived)
    return ratio, float(cross / norm) if norm > 0 else 1.0


def check_kinematics(
    displacement, acceleration, sample_rate: float, *, source: str, names=("", ""), strict=True
) -> list:
    """Acceleration must be the second derivative of displacement (same units, same sign)."""
    ratio, correlation = kinematic_ratio(displacement, acceleration, sample_rate)
    label = f"channels '{names[1]}' (acceleration) and '{names[0]}' (displacement)"
    problems = []
    if correlation < -0.5:
        problems.append(
            f"{label} have opposite signs (x'' should equal d^2x/dt^2); give one of them sign = -1"
        )
    if not (1.0 / KINEMATIC_ERROR <= ratio <= KINEMATIC_ERROR):
        problems.append(
            f"{label} disagree in magnitude by a factor {ratio:.3g} (x'' vs d^2x/dt^2): "
            "a factor near 1e-3 or 1e3 suggests mm vs m, near 0.1 or 9.8 g vs m/s^2; "
            "check the units"
        )
    if problems and strict:
        raise InputError(problems[0], source=source)
    warnings = [f"{source}: {p}" for p in problems]
    if not problems and not (1.0 / KINEMATIC_WARN <= ratio <= KINEMATIC_WARN):
        warnings.append(
            f"{source}: {label} differ in magnitude by a factor {ratio:.3g} "
            "(x'' vs d^2x/dt^2); check sensitivities and units"
        )
    return warnings
