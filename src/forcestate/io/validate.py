"""Checks of raw lab data: errors for broken data, warnings for suspicious data.

Each check is a pure function on numpy arrays.  Errors raise
:class:`~forcestate.errors.InputError` with one line naming the file, the channel and
the problem; warnings are returned as strings and end up in ``Recording.warnings``.
"""

from __future__ import annotations

import numpy as np

from forcestate.errors import InputError

TIME_JITTER_ERROR = 0.25  # deviation from a uniform grid, fraction of a step, that is an error
TIME_JITTER_WARN = 0.01  # ... and that is worth a warning
MIN_CYCLES = 2.0  # fewer excitation cycles than this cannot fill a force-state map
FEW_CYCLES = 5.0
CLIP_ERROR_FRACTION = 0.005  # samples stuck at the rails, fraction of the record
DISPLACEMENT_LIMITS = (1e-10, 1.0)  # plausible peak |x| of a joint [m]
ACCELERATION_LIMITS = (1e-6, 1e5)  # plausible peak |x''| [m/s^2]
KINEMATIC_ERROR = 4.0  # x'' and d^2x/dt^2 disagree by more than this factor: wrong units
KINEMATIC_WARN = 1.5
KINEMATIC_SAMPLES = 1 << 18  # the units check compares at most this many samples


def _list_samples(indices: np.ndarray, limit: int = 5) -> str:
    shown = ", ".join(str(int(i)) for i in indices[:limit])
    return shown + (", ..." if indices.size > limit else "")


MAX_MAGNITUDE = 1e150  # squares and products of larger values overflow float64


def finite_values(values, *, source: str, channel: str) -> np.ndarray:
    """``values`` as a 1-D float array; NaN/inf are an error saying how many and where."""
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
            return array
    nan = np.isnan(array)
    inf = np.isinf(array)
    if not (nan.any() or inf.any()) and array.size and np.abs(array).max() > MAX_MAGNITUDE:
        raise InputError(
            f"values up to {np.abs(array).max():.3g} overflow double-precision sums of squares "
            f"(|value| must stay below {MAX_MAGNITUDE:.0e}); a wrong unit or scale?",
            source=source,
            channel=channel,
        )
    if nan.any() or inf.any():
        where = np.flatnonzero(nan | inf)
        raise InputError(
            f"{where.size} non-finite value(s) ({int(nan.sum())} NaN, {int(inf.sum())} inf) "
            f"of {array.size}, "
            f"at sample(s) {_list_samples(where)} (counting from 0)",
            source=source,
            channel=channel,
        )
    return array


def _extremes(values: np.ndarray) -> tuple:
    """(min, max) of an array as floats, NaN for an empty one (no temporaries)."""
    if values.size == 0:
        return float("nan"), float("nan")
    return float(values.min()), float(values.max())


TIME_CHUNK = 1 << 18  # the time checks walk the column in chunks of this many samples
MEDIAN_STEPS = 1 << 20  # the median step is taken over at most this many steps


def _chunks(n: int, size: int = TIME_CHUNK):
    return ((lo, min(lo + size, n)) for lo in range(0, n, size))


def _uniform_grid(time: np.ndarray) -> tuple:
    """(step, start) of the least-squares line time ~ start + step * index [s].

    The sums over the index are closed-form; times are taken relative to the first and
    summed chunk by chunk (no temporaries the size of the record).
    """
    n = time.size
    centre = 0.5 * (n - 1)
    total = weighted = 0.0
    for lo, hi in _chunks(n):
        relative = time[lo:hi] - time[0]
        total += float(relative.sum())
        weighted += float(np.dot(np.arange(lo, hi, dtype=float), relative))
    mean = total / n
    # sum_i (i - centre) (t_i - mean) = sum_i i t_i - centre n mean; sum_i (i - centre)^2:
    spread = n * (n * n - 1.0) / 12.0
    step = (weighted - centre * n * mean) / spread
    return step, float(time[0]) + mean - step * centre


def _median_step(time: np.ndarray) -> float:
    """Median of the time steps [s]: of all of them up to 2^20, else of 16 spread blocks."""
    n = time.size
    if n - 1 <= MEDIAN_STEPS:
        return float(np.median(np.diff(time)))
    length = MEDIAN_STEPS // 16
    starts = np.linspace(0, n - length - 1, 16).astype(np.int64)
    return float(np.median(np.concatenate([np.diff(time[s : s + length + 1]) for s in starts])))


def _check_steps(time: np.ndarray, median: float, *, source: str, channel: str) -> None:
    """Times must increase, and no step may be a whole number (2, 3...) of median steps."""
    gaps, first = 0, None
    for lo, hi in _chunks(time.size - 1):
        steps = np.diff(time[lo : hi + 1])
        bad = np.flatnonzero(steps <= 0)
        if bad.size:
            at = lo + int(bad[0]) + 1
            raise InputError(
                f"time is not increasing at sample {at} "
                f"({time[at - 1]:.9g} s then {time[at]:.9g} s)",
                source=source,
                channel=channel,
            )
        ratio = steps / median  # a missing sample lands on the grid (2, 3... steps); jitter not
        found = np.flatnonzero((ratio > 1.5) & (np.abs(ratio - np.round(ratio)) < 0.25))
        if found.size and first is None:
            first = (lo + int(found[0]), float(ratio[found[0]]))
        gaps += found.size
    if gaps:
        raise InputError(
            f"time has {gaps} gap(s), the first after sample {first[0]} "
            f"({first[1]:.3g} steps long); samples are missing",
            source=source,
            channel=channel,
        )


def _worst_deviation(time: np.ndarray, step: float, start: float) -> tuple:
    """(largest |time - grid| in steps, its sample) over the uniform grid start + step i."""
    worst, where = -1.0, 0
    for lo, hi in _chunks(time.size):
        deviation = np.arange(lo, hi, dtype=float)
        deviation *= step
        deviation += start
        np.subtract(time[lo:hi], deviation, out=deviation)
        np.abs(deviation, out=deviation)
        index = int(np.argmax(deviation))
        if deviation[index] > worst:
            worst, where = float(deviation[index]), lo + index
    return worst / step, where


def time_base(time: np.ndarray, *, source: str, channel: str = "time") -> tuple:
    """Sample rate [Hz], start time [s] and warnings of a time column [s].

    The rate comes from a least-squares line through the times, so times printed with
    few digits still give an accurate rate (in closed form over the sample index, O(n),
    in chunks of 2^18 samples).
    """
    if time.size < 2:
        raise InputError("the time column has fewer than 2 samples", source=source, channel=channel)
    _check_steps(time, _median_step(time), source=source, channel=channel)
    step, start = _uniform_grid(time)
    worst, where = _worst_deviation(time, step, start)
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


def check_not_constant(values: np.ndarray, *, source: str, channel: str) -> None:
    """A channel that does not change carries no information: an error."""
    low, high = _extremes(values)
    spread, level = high - low, max(abs(low), abs(high))
    if spread == 0.0 or spread <= 1e-12 * level:
        raise InputError(
            f"is constant ({values[0]:.6g}); is the sensor connected?",
            source=source,
            channel=channel,
        )


def check_clipping(values: np.ndarray, *, source: str, channel: str) -> list:
    """Samples stuck at the extreme values in flat runs mean a saturated sensor.

    Returns warnings for a few such samples; raises when more than
    ``CLIP_ERROR_FRACTION`` of the record is at the rails.
    """
    low, high = _extremes(values)
    tolerance = 1e-9 * (high - low)
    stuck = 0
    # |x - rail| <= tolerance, one comparison each (every sample lies between the rails)
    for at in (values >= high - tolerance, values <= low + tolerance):
        runs = at[1:] & at[:-1]  # two neighbours both on the rail
        if runs.any():
            stuck += int(at.sum())
    if stuck == 0:
        return []
    fraction = stuck / values.size
    if fraction > CLIP_ERROR_FRACTION and stuck >= 4:
        raise InputError(
            f"is clipped: {stuck} samples ({100 * fraction:.2g} %) sit at the extreme values "
            f"{values.min():.6g} / {values.max():.6g}; the sensor or its range saturated",
            source=source,
            channel=channel,
        )
    return [f"{source}: channel '{channel}' may be clipped ({stuck} samples at its extremes)"]


def count_cycles(values: np.ndarray) -> float:
    """Excitation cycles: zero crossings of the mean-removed signal, with hysteresis.

    Walks the record in chunks of 2^18 samples (no temporaries the size of the record).
    """
    values = np.asarray(values, dtype=float)
    mean = float(np.mean(values))
    squares = sum(float(np.sum((values[lo:hi] - mean) ** 2)) for lo, hi in _chunks(values.size))
    level = 0.1 * float(np.sqrt(squares / values.size))
    if level == 0.0:
        return 0.0
    changes, last, seen = 0, 0, 0
    for lo, hi in _chunks(values.size):
        centred = values[lo:hi] - mean
        signs = np.where(centred > level, 1, np.where(centred < -level, -1, 0))
        signs = signs[signs != 0]
        if signs.size == 0:
            continue
        seen += signs.size
        changes += int(np.count_nonzero(np.diff(signs))) + int(last != 0 and signs[0] != last)
        last = int(signs[-1])
    if seen < 2:
        return 0.0
    return float(changes) / 2.0


def check_cycles(force: np.ndarray, *, source: str, channel: str) -> list:
    """Too few excitation cycles cannot fill a force-state map."""
    cycles = count_cycles(force)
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


def _magnitude(values, limits, what, unit, hint, *, source, channel, strict) -> list:
    peak = max(abs(v) for v in _extremes(values))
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


def check_magnitudes(channels: dict, *, source: str, strict: bool = True) -> list:
    """Displacement and acceleration magnitudes that suggest a wrong unit.

    Parameters
    ----------
    channels : dict of str to (name, ndarray)
        SI data by role name.
    """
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
