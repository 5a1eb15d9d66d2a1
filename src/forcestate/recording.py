"""Recordings: validated channels of force and motion on one time base.

A :class:`Recording` is what every reader returns and what the pipeline consumes.
All data inside are SI: force [N], displacement [m], velocity [m/s],
acceleration [m/s^2]; unit conversion happens only in :mod:`forcestate.io`.
The sampling convention is one sample rate ``fs`` in Hz, checked by
:func:`check_sample_rate` and nowhere else.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from forcestate.errors import InputError


class Role(StrEnum):
    """What a channel measures, with its SI unit."""

    FORCE = "force"
    DISPLACEMENT = "displacement"
    VELOCITY = "velocity"
    ACCELERATION = "acceleration"

    @property
    def si_unit(self) -> str:
        return _SI_UNITS[self]


_SI_UNITS = {
    Role.FORCE: "N",
    Role.DISPLACEMENT: "m",
    Role.VELOCITY: "m/s",
    Role.ACCELERATION: "m/s^2",
}

MOTION_ROLES = (Role.DISPLACEMENT, Role.VELOCITY, Role.ACCELERATION)


def check_sample_rate(sample_rate: float, *, source: str | None = None) -> float:
    """Validate a sample rate ``fs`` [Hz] and return it as a float.

    Raises
    ------
    InputError
        If the rate is not a finite positive number.
    """
    try:
        rate = float(sample_rate)
    except (TypeError, ValueError):
        raise InputError(f"sample rate {sample_rate!r} is not a number", source=source) from None
    if not np.isfinite(rate) or rate <= 0.0:
        raise InputError(f"sample rate must be finite and positive, got {rate!r} Hz", source=source)
    return rate


def check_recording(recording, *, caller: str) -> Recording:
    """``recording`` if it is a :class:`Recording`, else a one-line :class:`InputError`.

    ``caller`` names the public function in the message (a dict of arrays, a path or a
    tuple given where a record belongs would otherwise fail deep inside with an
    ``AttributeError``).
    """
    if isinstance(recording, Recording):
        return recording
    hint = (
        "read a file with forcestate.io.read_recording(path)"
        if isinstance(recording, (str, bytes)) or hasattr(recording, "__fspath__")
        else "build one with forcestate.Recording.from_arrays(sample_rate=..., force=..., "
        "displacement=..., acceleration=...)"
    )
    raise InputError(
        f"{caller} needs a forcestate.Recording, got {type(recording).__name__}; {hint}"
    )


def check_signal(
    values, *, name: str, source: str | None = None, length: int | None = None
) -> np.ndarray:
    """Return ``values`` as a finite 1-D float array or raise a one-line InputError.

    The file readers' rules: numbers only (complex, boolean, text and date arrays are
    refused, not converted), finite, and no |value| above
    :data:`forcestate.io.validate.MAX_MAGNITUDE` (whose squares overflow).
    """
    from forcestate.io.validate import MAX_MAGNITUDE, too_large

    given = values if isinstance(values, np.ndarray) else np.asarray(values)
    kind = given.dtype.kind
    if kind == "c":
        raise InputError(
            f"is complex ({given.dtype}); a measured signal is real (pass its real part "
            "if the imaginary one is noise)",
            source=source,
            channel=name,
        )
    if kind == "b":
        raise InputError(
            "is boolean; a measured signal is numbers (convert it if 0/1 is meant)",
            source=source,
            channel=name,
        )
    if kind not in "iufO":
        raise InputError(f"array has non-numeric dtype {given.dtype}", source=source, channel=name)
    try:
        array = np.asarray(given, dtype=float)
    except (TypeError, ValueError):
        raise InputError("contains non-numeric values", source=source, channel=name) from None
    if array.ndim != 1:
        raise InputError(
            f"must be one-dimensional, got shape {array.shape}", source=source, channel=name
        )
    # two reductions, no temporaries: min and max propagate NaN and inf
    low, high = (float(array.min()), float(array.max())) if array.size else (0.0, 0.0)
    if not (np.isfinite(low) and np.isfinite(high)):
        bad = ~np.isfinite(array)
        where = np.flatnonzero(bad)
        raise InputError(
            f"{where.size} non-finite value(s) (NaN or inf), first at sample {where[0]}",
            source=source,
            channel=name,
        )
    if max(-low, high) > MAX_MAGNITUDE:
        raise too_large(max(-low, high), source=source, channel=name)
    if length is not None and array.size != length:
        raise InputError(
            f"has {array.size} samples but the record has {length}", source=source, channel=name
        )
    return array


def check_start_time(start_time, *, source: str | None = None) -> float:
    """``start_time`` [s] as a finite float, else a one-line InputError."""
    try:
        start = float(start_time)
    except (TypeError, ValueError):
        raise InputError(f"start time {start_time!r} is not a number", source=source) from None
    if not np.isfinite(start):
        raise InputError(f"start time must be finite, got {start!r} s", source=source)
    return start


@dataclass(frozen=True)
class Channel:
    """One measured signal in SI units.

    Attributes
    ----------
    name : str
        Name of the channel in the source file.
    role : Role
        What the channel measures.
    data : ndarray, shape (n_samples,)
        Samples in the SI unit of ``role``.
    unit : str
        Unit of the data as read from the file, before conversion to SI.
    scale : float
        Factor applied to the file's values to obtain SI (including sensitivity and sign).
    offset : float
        Offset subtracted (in SI) after scaling.
    """

    name: str
    role: Role
    data: np.ndarray
    unit: str = ""
    scale: float = 1.0
    offset: float = 0.0

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "role": self.role.value,
            "unit_in_file": self.unit or self.role.si_unit,
            "unit": self.role.si_unit,
            "scale_to_si": self.scale,
            "offset": self.offset,
        }


@dataclass(frozen=True)
class Recording:
    """A validated multi-channel record on one uniform time base.

    Attributes
    ----------
    sample_rate : float
        Sample rate fs [Hz].
    channels : dict of Role to Channel
        The measured channels; force is required, and at least one motion channel.
    start_time : float
        Time of the first sample [s].
    source : str
        Where the data came from (a path or ``"<memory>"``).
    warnings : tuple of str
        Suspicious but usable properties of the data, carried into every result.
    """

    sample_rate: float
    channels: dict[Role, Channel]
    start_time: float = 0.0
    source: str = "<memory>"
    warnings: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self):
        check_sample_rate(self.sample_rate, source=self.source)
        if Role.FORCE not in self.channels:
            raise InputError("no force channel", source=self.source)
        if not any(role in self.channels for role in MOTION_ROLES):
            raise InputError(
                "no motion channel (need displacement, velocity or acceleration)",
                source=self.source,
            )
        lengths = {role: ch.data.size for role, ch in self.channels.items()}
        n = lengths[Role.FORCE]
        for role, size in lengths.items():
            if size != n:
                raise InputError(
                    f"has {size} samples but force has {n}",
                    source=self.source,
                    channel=self.channels[role].name,
                )
        if n < 16:
            raise InputError(f"only {n} samples; at least 16 are needed", source=self.source)

    @classmethod
    def from_arrays(
        cls,
        *,
        sample_rate: float,
        force,
        displacement=None,
        velocity=None,
        acceleration=None,
        start_time: float = 0.0,
        source: str = "<memory>",
        warnings: tuple = (),
    ) -> Recording:
        """Build a recording from SI arrays, validating each one.

        Parameters
        ----------
        sample_rate : float
            Sample rate fs [Hz].
        force : array_like, shape (n_samples,)
            Applied force [N].
        displacement, velocity, acceleration : array_like, shape (n_samples,), optional
            Measured motion [m], [m/s], [m/s^2]; at least one is required.
        """
        given = {
            Role.FORCE: force,
            Role.DISPLACEMENT: displacement,
            Role.VELOCITY: velocity,
            Role.ACCELERATION: acceleration,
        }
        from forcestate.io.validate import check_not_constant

        channels = {}
        for role, values in given.items():
            if values is None:
                continue
            data = check_signal(values, name=role.value, source=source)
            channels[role] = Channel(name=role.value, role=role, data=data)
        recording = cls(
            sample_rate=sample_rate,
            channels=channels,
            start_time=check_start_time(start_time, source=source),
            source=source,
            warnings=tuple(warnings),
        )
        # as every file reader does: a constant channel is a disconnected sensor
        for role, channel in channels.items():
            check_not_constant(channel.data, source=source, channel=role.value)
        return recording

    @property
    def n_samples(self) -> int:
        return self.channels[Role.FORCE].data.size

    @property
    def time(self) -> np.ndarray:
        """Sample times [s], shape (n_samples,)."""
        return self.start_time + np.arange(self.n_samples) / self.sample_rate

    def get(self, role: Role) -> np.ndarray | None:
        """The SI data of ``role``, or None when the channel is absent."""
        channel = self.channels.get(Role(role))
        return None if channel is None else channel.data

    @property
    def force(self) -> np.ndarray:
        return self.channels[Role.FORCE].data

    @property
    def displacement(self) -> np.ndarray | None:
        return self.get(Role.DISPLACEMENT)

    @property
    def velocity(self) -> np.ndarray | None:
        return self.get(Role.VELOCITY)

    @property
    def acceleration(self) -> np.ndarray | None:
        return self.get(Role.ACCELERATION)

    @property
    def motion_roles(self) -> tuple:
        return tuple(role for role in MOTION_ROLES if role in self.channels)

    def slice(self, start: int, stop: int) -> Recording:
        """The samples ``start:stop`` as a new recording."""
        channels = {
            role: Channel(ch.name, ch.role, ch.data[start:stop], ch.unit, ch.scale, ch.offset)
            for role, ch in self.channels.items()
        }
        return Recording(
            sample_rate=self.sample_rate,
            channels=channels,
            start_time=self.start_time + start / self.sample_rate,
            source=self.source,
            warnings=self.warnings,
        )

    def to_dict(self) -> dict:
        return {
            "source": self.source,
            "sample_rate": {"value": self.sample_rate, "unit": "Hz"},
            "n_samples": self.n_samples,
            "channels": [ch.to_dict() for ch in self.channels.values()],
            "warnings": list(self.warnings),
        }
