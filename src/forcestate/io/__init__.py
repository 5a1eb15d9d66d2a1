"""Reading recordings and writing results.

Readers return a validated :class:`~forcestate.recording.Recording` in SI units;
writers are atomic (temporary file, then rename), so an interrupted run never
leaves a half-written result.
"""

from forcestate.io.atomic import atomic_write_text, write_csv_rows, write_json
from forcestate.io.tabular import read_csv, read_npz, read_recording

__all__ = [
    "atomic_write_text",
    "read_csv",
    "read_npz",
    "read_recording",
    "write_csv_rows",
    "write_json",
]
