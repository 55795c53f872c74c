"""3DGS PLY files: bit-exact round trip, the standard layout, clear errors on bad files."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from reconstruction.splats.model import Splats
from reconstruction.splats.ply import PlyError, read_ply, to_array, write_ply


def _splats(n=50, degree=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    k = (degree + 1) ** 2
    return Splats(torch.randn(n, 3, generator=g), torch.randn(n, 4, generator=g),
                  torch.randn(n, 3, generator=g), torch.randn(n, generator=g),
                  torch.randn(n, 1, 3, generator=g), torch.randn(n, k - 1, 3, generator=g))


@pytest.mark.parametrize("degree", [0, 1, 3])
def test_round_trip_is_bit_exact(tmp_path, degree):
    s = _splats(degree=degree)
    p = write_ply(tmp_path / "s.ply", s)
    r = read_ply(p)
    for k, v in s.tensors().items():
        got = getattr(r, k)
        assert got.shape == v.shape, k
        assert np.array_equal(got.numpy().view(np.uint32), v.numpy().view(np.uint32)), k
    assert r.sh_degree == degree
    write_ply(tmp_path / "t.ply", r)
    assert (tmp_path / "t.ply").read_bytes() == p.read_bytes()


def test_standard_layout(tmp_path):
    s = _splats(n=3, degree=1)
    raw = write_ply(tmp_path / "s.ply", s).read_bytes()
    header = raw[: raw.index(b"end_header\n")].decode()
    props = [ln.split()[2] for ln in header.splitlines() if ln.startswith("property")]
    assert props[:9] == ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    assert props[9:18] == [f"f_rest_{i}" for i in range(9)]
    assert props[18:] == ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1",
                          "rot_2", "rot_3"]
    assert "format binary_little_endian 1.0" in header
    # f_rest is channel-major: f_rest_0..2 are the red coefficients of bases 1..3
    arr = to_array(s)
    assert arr[0, 9] == s.shN[0, 0, 0] and arr[0, 10] == s.shN[0, 1, 0]
    assert arr[0, 12] == s.shN[0, 0, 1]


def test_refuses_to_overwrite(tmp_path):
    write_ply(tmp_path / "s.ply", _splats())
    with pytest.raises(FileExistsError, match="refusing to overwrite"):
        write_ply(tmp_path / "s.ply", _splats())


def test_truncated_and_corrupt_files(tmp_path):
    raw = write_ply(tmp_path / "s.ply", _splats()).read_bytes()
    cases = {
        "truncated": raw[:-7],
        "trailing bytes": raw + b"\0\0\0\0",
        "not a PLY": b"hello" + raw,
        "ascii": raw.replace(b"binary_little_endian", b"ascii"),
        "missing property rot_3": raw.replace(b"property float rot_3\n", b""),
        "SH degree": raw.replace(b"property float f_rest_44\n", b""),
    }
    for why, data in cases.items():
        p = tmp_path / "bad.ply"
        p.write_bytes(data)
        with pytest.raises(PlyError) as e:
            read_ply(p)
        assert str(p) in str(e.value), why
        key = {"not a PLY": "not a PLY", "ascii": "not supported",
               "missing property rot_3": "missing property rot_3",
               "SH degree": "SH degree"}.get(why, why)
        assert key in str(e.value), (why, str(e.value))
    nan = bytearray(raw)
    off = raw.index(b"end_header\n") + len(b"end_header\n")
    nan[off : off + 4] = np.array([np.nan], "<f4").tobytes()
    (tmp_path / "nan.ply").write_bytes(bytes(nan))
    with pytest.raises(PlyError, match="non-finite"):
        read_ply(tmp_path / "nan.ply")
    with pytest.raises(FileNotFoundError):
        read_ply(tmp_path / "none.ply")
