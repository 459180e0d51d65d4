from pathlib import Path

import numpy as np
import pytest

from litematch_sdk.geometry.pointcloud import depth_to_points, write_ply

NAN = np.nan
#: fx=2, fy=4, cx=1, cy=0.5; x = (u - cx) z / fx, y = (v - cy) z / fy.
DEPTH = np.array([[2.0, NAN, 4.0], [0.0, 1.0, 8.0]], dtype=np.float32)
INTRINSICS = (2.0, 4.0, 1.0, 0.5)
POINTS = np.array([[-1.0, -0.25, 2.0],      # u=0 v=0
                   [2.0, -0.5, 4.0],        # u=2 v=0
                   [0.0, 0.125, 1.0],       # u=1 v=1
                   [4.0, 1.0, 8.0]],        # u=2 v=1
                  dtype=np.float32)
PLY_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")])
PROPERTIES = ["property float x", "property float y", "property float z",
              "property uchar red", "property uchar green", "property uchar blue"]


def read_ply(path: Path) -> tuple[list[str], np.ndarray]:
    """(header lines, vertices) of a PLY file this SDK writes, parsed independently of it."""
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    count = int(next(line for line in header if line.startswith("element vertex")).split()[-1])
    if "format binary_little_endian 1.0" in header:
        assert len(data) - end == count * PLY_DTYPE.itemsize
        return header, np.frombuffer(data, dtype=PLY_DTYPE, offset=end)
    rows = np.loadtxt(data[end:].decode("ascii").splitlines(), ndmin=2) if count else np.zeros((0, 6))
    assert len(rows) == count
    v = np.empty(count, dtype=PLY_DTYPE)
    for i, name in enumerate(PLY_DTYPE.names):
        v[name] = rows[:, i]
    return header, v


def test_depth_to_points_matches_hand_computed_pinhole():
    points, mask = depth_to_points(DEPTH, *INTRINSICS)
    np.testing.assert_array_equal(mask, [[True, False, True], [False, True, True]])
    assert points.dtype == np.float32
    np.testing.assert_allclose(points, POINTS, rtol=0, atol=1e-7)


def test_depth_to_points_max_depth_drops_far_points():
    points, mask = depth_to_points(DEPTH, *INTRINSICS, max_depth=4.0)
    np.testing.assert_array_equal(mask, [[True, False, True], [False, True, False]])
    np.testing.assert_allclose(points, POINTS[:3], atol=1e-7)


@pytest.mark.parametrize("kw, match", [({"max_depth": 0.0}, "max_depth must be > 0"),
                                       ({"fx": -1.0}, "fx must be a positive focal length")])
def test_depth_to_points_rejects_bad_parameters(kw, match):
    args = dict(zip(("fx", "fy", "cx", "cy"), INTRINSICS)) | kw
    with pytest.raises(ValueError, match=match):
        depth_to_points(DEPTH, **args)


def test_depth_to_points_rejects_non_2d_depth():
    with pytest.raises(ValueError, match="HxW"):
        depth_to_points(DEPTH[None], *INTRINSICS)


@pytest.mark.parametrize("binary", [True, False])
def test_write_ply_round_trips_header_and_vertices(tmp_path, binary):
    colors = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [7, 8, 9]], dtype=np.uint8)
    points = POINTS + np.float32(1e-3)            # not exactly representable: checks float32 precision
    path = write_ply(tmp_path / "cloud.ply", points, colors, binary=binary)
    assert path == tmp_path / "cloud.ply"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cloud.ply"]     # no temporary left behind
    header, v = read_ply(path)
    fmt = "binary_little_endian" if binary else "ascii"
    assert header[:2] == ["ply", f"format {fmt} 1.0"]
    assert "element vertex 4" in header
    assert [h for h in header if h.startswith("property")] == PROPERTIES
    np.testing.assert_array_equal(np.stack([v["x"], v["y"], v["z"]], axis=1), points)
    np.testing.assert_array_equal(np.stack([v["r"], v["g"], v["b"]], axis=1), colors)


def test_write_ply_empty_cloud_is_valid(tmp_path):
    header, v = read_ply(write_ply(tmp_path / "e.ply", np.zeros((0, 3)), np.zeros((0, 3), np.uint8), binary=False))
    assert "element vertex 0" in header and len(v) == 0


@pytest.mark.parametrize("points, colors, match", [
    (np.zeros((2, 2)), np.zeros((2, 3), np.uint8), r"points must be an \(N, 3\) array"),
    (np.zeros((2, 3)), np.zeros((2, 3), np.float32), "colors must be a uint8"),
    (np.zeros((2, 3)), np.zeros((3, 3), np.uint8), "colors must be a uint8"),
    (np.array([[0, 0, np.nan], [0, 0, 1]]), np.zeros((2, 3), np.uint8), "1 points have NaN/inf"),
])
def test_write_ply_rejects_bad_arrays_and_leaves_nothing(tmp_path, points, colors, match):
    with pytest.raises(ValueError, match=match):
        write_ply(tmp_path / "bad.ply", points, colors)
    assert list(tmp_path.iterdir()) == []
