"""The .npz reader maps uncompressed members instead of copying them (issue 13)."""

import numpy as np

from forcestate.io import read_npz
from forcestate.io.npzmap import mapped_npz


def _columns(n=4000):
    rng = np.random.default_rng(5)
    t = np.arange(n) / 1000.0
    x = 1e-3 * np.sin(2 * np.pi * 10 * t)
    return {
        "time": t,
        "force": 100 * np.sin(2 * np.pi * 10 * t) + rng.standard_normal(n),
        "displacement": x,
        "acceleration": -((2 * np.pi * 10) ** 2) * x,
        "matrix": np.arange(12, dtype=np.int32).reshape(3, 4),
        "fortran": np.asfortranarray(np.arange(6.0).reshape(2, 3)),
    }


def test_stored_members_are_read_only_views_equal_to_numpy_load(tmp_path):
    path = tmp_path / "rec.npz"
    columns = _columns()
    np.savez(path, **columns)
    mapped = mapped_npz(path)
    assert mapped is not None, "np.savez stores its members: they should be mapped"
    with np.load(path) as archive:
        assert sorted(mapped) == sorted(archive.files)
        for name in archive.files:
            np.testing.assert_array_equal(mapped[name], archive[name], err_msg=name)
            assert mapped[name].dtype == archive[name].dtype, name
    assert not mapped["force"].flags.writeable, "a view of the file is read-only"


def test_compressed_members_fall_back_to_numpy_load_with_the_same_recording(tmp_path):
    columns = {k: v for k, v in _columns().items() if v.ndim == 1}
    stored, packed = tmp_path / "a.npz", tmp_path / "b.npz"
    np.savez(stored, **columns)
    np.savez_compressed(packed, **columns)
    assert mapped_npz(packed) is None, "a deflated member cannot be mapped"
    first, second = read_npz(stored), read_npz(packed)
    assert first.sample_rate == second.sample_rate
    for role, channel in first.channels.items():
        np.testing.assert_array_equal(
            channel.data, second.channels[role].data, err_msg=f"{role.value} [SI]"
        )


def test_a_file_that_is_not_a_zip_is_left_to_numpy(tmp_path):
    path = tmp_path / "x.npz"
    path.write_bytes(b"not a zip archive at all")
    assert mapped_npz(path) is None


def test_a_member_whose_local_header_lies_past_the_end_is_left_to_numpy(tmp_path):
    """A damaged central directory (found by hypothesis): no struct.error from the map."""
    import struct

    from forcestate.errors import InputError

    path = tmp_path / "damaged.npz"
    np.savez(path, force=np.arange(10.0))
    data = bytearray(path.read_bytes())
    entry = data.rfind(b"PK\x01\x02")  # the central directory entry of the member
    struct.pack_into("<I", data, entry + 42, len(data) - 5)  # its local header's offset
    path.write_bytes(bytes(data))
    assert mapped_npz(path) is None
    try:
        read_npz(path)
    except InputError as error:
        assert "damaged.npz" in str(error), str(error)
    else:
        raise AssertionError("a damaged archive was read without an error")


def test_a_zip_version_zipfile_cannot_read_is_a_one_line_refusal(tmp_path):
    """A damaged 'version needed to extract' (found by hypothesis: zipfile raises
    NotImplementedError "zip file version 6.4"), refused in one line, no traceback."""
    import struct

    import pytest

    from forcestate.errors import InputError

    path = tmp_path / "version.npz"
    np.savez(path, force=np.arange(10.0))
    data = bytearray(path.read_bytes())
    entry = data.rfind(b"PK\x01\x02")
    struct.pack_into("<H", data, entry + 6, 64)  # version needed to extract: 6.4
    path.write_bytes(bytes(data))
    assert mapped_npz(path) is None
    with pytest.raises(InputError, match=r"not a readable \.npz file") as info:
        read_npz(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)
