"""The Silverbox benchmark: the data, its standard split and the error table.

The Silverbox (Wigren & Schoukens 2013) is an electronic Duffing-like oscillator,
m y'' + d y' + k(y) y = u, with only input u (acts as force) and output y (acts as
displacement) measured at fs = 1e7 / 2**14 Hz, i.e. about 9 samples per resonance
period.  Values are volts; here they are treated as N and m numerically.

This module holds no method of its own: the states (``identify --estimator spectral``,
:mod:`forcestate.estimation.spectral`), the compliance-weighted fit (``identify
--objective displacement``, :mod:`forcestate.fit.objective`) and the refinement
(``--refine simulation``) are the package's; here are the loader, the split, a CSV
writer of a segment (what the CLI reads) and the free-run error table.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from forcestate.errors import InputError
from forcestate.model import IdentifiedModel
from forcestate.recording import check_signal

SAMPLE_RATE = 1e7 / 2**14
ARROW = (100, 40575)
ARROW_NO_EXTRAPOLATION = (100, 100 + 32000)
MULTISINE = (40650, 127400)
ESTIMATION_FRACTION = 0.75
INITIAL_SAMPLES = 50
PUBLISHED_RMS_MV = {
    "BLA": {"arrow": 13.5},
    "NARX": {"arrow": 4.15, "arrow_no_extrapolation": 2.23, "multisine_test": 7.73},
    "SUBNET": {"arrow": 1.4},
    "PNLSS": {"arrow": 0.3},
}


@dataclass(frozen=True)
class SilverboxData:
    """The Silverbox record and its standard split.

    Attributes
    ----------
    force : ndarray, shape (131072,)
        Input V1 [V], used as the applied force [N].
    displacement : ndarray, shape (131072,)
        Output V2 [V], used as the displacement [m].
    sample_rate : float
        fs = 1e7 / 2**14 [Hz].
    segments : dict of str to (int, int)
        ``estimation``, ``arrow``, ``arrow_no_extrapolation``, ``multisine_test``:
        0-based [start, stop) sample ranges.
    source : str
        The file read.
    """

    force: np.ndarray
    displacement: np.ndarray
    sample_rate: float
    segments: dict[str, tuple[int, int]]
    source: str

    def segment(self, name: str) -> tuple:
        """(force, displacement) of one segment, each shape (stop - start,)."""
        try:
            start, stop = self.segments[name]
        except KeyError:
            raise InputError(
                f"unknown Silverbox segment '{name}'; choose from {', '.join(self.segments)}"
            ) from None
        return self.force[start:stop], self.displacement[start:stop]


def silverbox_segments() -> dict:
    """The standard split (see the data README): estimation and the three test sets."""
    start, stop = MULTISINE
    split = start + int(ESTIMATION_FRACTION * (stop - start))
    return {
        "estimation": (start, split),
        "arrow": ARROW,
        "arrow_no_extrapolation": ARROW_NO_EXTRAPOLATION,
        "multisine_test": (split, stop),
    }


def load_silverbox(path) -> SilverboxData:
    """Read ``SNLS80mV.mat`` (variables V1 input, V2 output).

    Raises
    ------
    InputError
        When the file is missing or lacks V1/V2 of equal length.
    """
    from scipy.io import loadmat

    path = Path(path)
    if not path.is_file():
        raise InputError("Silverbox file not found", source=str(path))
    try:
        content = loadmat(path)
    except (ValueError, OSError) as exc:
        raise InputError(f"not a readable MATLAB file ({exc})", source=str(path)) from None
    if "V1" not in content or "V2" not in content:
        raise InputError("needs variables V1 (input) and V2 (output)", source=str(path))
    force = check_signal(np.ravel(content["V1"]), name="V1", source=str(path))
    displacement = check_signal(
        np.ravel(content["V2"]), name="V2", source=str(path), length=force.size
    )
    if force.size < MULTISINE[1]:
        raise InputError(f"has {force.size} samples, the split needs {MULTISINE[1]}")
    return SilverboxData(force, displacement, SAMPLE_RATE, silverbox_segments(), str(path))


def write_segment(data: SilverboxData, name: str, path) -> Path:
    """One segment as the CSV a user gives the CLI: columns time [s], force, displacement."""
    from forcestate.io.atomic import write_csv_rows

    force, displacement = data.segment(name)
    time = np.arange(force.size) / data.sample_rate
    return write_csv_rows(
        Path(path), ["time", "force", "displacement"], zip(time, force, displacement, strict=True)
    )


def rms(values) -> float:
    """Root mean square of an array."""
    return float(np.sqrt(np.mean(np.square(values))))


@dataclass(frozen=True)
class TestErrors:
    """Free-run simulation errors of a model on the Silverbox test sets.

    Attributes
    ----------
    rms : dict of str to float
        RMS error [m] (i.e. [V]) per segment.
    initial : str
        How the initial state was set (``"measured"``: from the first 50 output samples).
    """

    rms: dict[str, float]
    initial: str

    def to_dict(self) -> dict:
        return {
            "rms_mV": {name: 1e3 * value for name, value in self.rms.items()},
            "initial": self.initial,
        }


def simulation_errors(
    model: IdentifiedModel, data: SilverboxData, segments=None, *, initial: str = "measured"
) -> TestErrors:
    """RMS free-run displacement error of ``model`` on the named segments.

    The initial state is fitted to the first :data:`INITIAL_SAMPLES` output samples
    (``initial="measured"``, allowed by the benchmark) or zero (``"rest"``); the error
    counts every sample of the segment.
    """
    from forcestate.freerun import simulate_model

    names = segments or ("arrow", "arrow_no_extrapolation", "multisine_test", "estimation")
    out = {}
    for name in names:
        force, measured = data.segment(name)
        sim = simulate_model(
            model,
            force,
            data.sample_rate,
            initial=initial,
            measured_displacement=measured,
            initial_samples=INITIAL_SAMPLES,
        )
        out[name] = rms(sim.displacement - measured)
    return TestErrors(out, initial)


__all__ = [
    "PUBLISHED_RMS_MV",
    "SAMPLE_RATE",
    "SilverboxData",
    "TestErrors",
    "load_silverbox",
    "silverbox_segments",
    "simulation_errors",
    "write_segment",
]
