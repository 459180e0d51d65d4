from __future__ import annotations

import struct
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from litematch_sdk.io import (
    ImageError,
    atomic_path,
    atomic_write,
    load_image,
    read_disparity,
    read_kitti_disparity,
    read_pfm,
    save_image,
    write_disparity,
    write_kitti_disparity,
    write_pfm,
)

# --------------------------------------------------------------------------- atomic writes

def test_atomic_write_keeps_suffix_and_leaves_no_temp(tmp_path: Path) -> None:
    seen: list[Path] = []

    def writer(tmp: Path) -> None:
        seen.append(tmp)
        tmp.write_text("new")

    out = atomic_write(tmp_path / "sub" / "a.png", writer)
    assert out.read_text() == "new"
    assert seen[0].parent == out.parent and seen[0].suffix == ".png" and seen[0] != out
    assert sorted(p.name for p in out.parent.iterdir()) == ["a.png"]


def test_atomic_path_failure_keeps_old_file(tmp_path: Path) -> None:
    dest = tmp_path / "a.txt"
    dest.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(dest) as tmp:
        tmp.write_text("half")
        raise RuntimeError("boom")
    assert dest.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]


# --------------------------------------------------------------------------- load_image

def test_load_image_uint8_grey_and_rgba() -> None:
    grey = np.array([[0, 10], [200, 255]], np.uint8)
    out = load_image(grey)
    assert out.dtype == np.float32 and out.shape == (2, 2, 3)
    assert np.array_equal(out[:, :, 1], grey.astype(np.float32)) and np.array_equal(out[..., 0], out[..., 2])
    rgba = np.zeros((2, 3, 4), np.uint8)
    rgba[..., 0], rgba[..., 3] = 7, 99
    assert np.array_equal(load_image(rgba), np.broadcast_to([7.0, 0.0, 0.0], (2, 3, 3)))


def test_load_image_scales_uint16_and_float() -> None:
    u16 = np.array([[0, 65535, 257]], np.uint16)
    assert np.allclose(load_image(u16)[0, :, 0], [0.0, 255.0, 1.0])
    unit = np.array([[0.0, 0.5, 1.0]], np.float64)
    assert np.allclose(load_image(unit)[0, :, 0], [0.0, 127.5, 255.0])
    full = np.array([[0.0, 2.0, 255.0]], np.float32)
    assert np.allclose(load_image(full)[0, :, 0], [0.0, 2.0, 255.0])
    with pytest.raises(ImageError, match="values up to 300, above 255; say its range with value_range"):
        load_image(np.array([[0.0, 2.0, 300.0]], np.float32))          # no longer clipped silently


def test_load_image_bgr_flag_flips_arrays_only() -> None:
    bgr = np.zeros((1, 1, 3), np.uint8)
    bgr[..., 0] = 200                                # blue in OpenCV order
    assert load_image(bgr, bgr=True)[0, 0].tolist() == [0.0, 0.0, 200.0]
    assert load_image(bgr)[0, 0].tolist() == [200.0, 0.0, 0.0]


def test_load_image_from_pil_and_files(tmp_path: Path) -> None:
    rgb = np.random.default_rng(0).integers(0, 256, (4, 5, 3), dtype=np.uint8)
    assert np.array_equal(load_image(Image.fromarray(rgb)), rgb.astype(np.float32))
    assert np.array_equal(load_image(Image.fromarray(rgb).convert("P").convert("RGB")),
                          load_image(Image.fromarray(rgb).convert("P")))
    save_image(tmp_path / "a.png", rgb)
    assert np.array_equal(load_image(str(tmp_path / "a.png"), bgr=True), rgb.astype(np.float32))
    rgb16 = (rgb.astype(np.uint16) * 257)
    cv2.imwrite(str(tmp_path / "b.png"), rgb16[:, :, ::-1])     # 16-bit colour PNG, BGR on disk
    assert np.allclose(load_image(tmp_path / "b.png"), rgb.astype(np.float32), atol=1e-3)


def test_load_image_errors(tmp_path: Path) -> None:
    with pytest.raises(ImageError, match="not found: .*nope.png"):
        load_image(tmp_path / "nope.png")
    (tmp_path / "bad.png").write_bytes(b"not a png at all")
    with pytest.raises(ImageError, match="cannot decode .*bad.png"):
        load_image(tmp_path / "bad.png")
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(ImageError, match="cannot decode .*empty.png"):
        load_image(tmp_path / "empty.png")
    with pytest.raises(ImageError, match="NaN or inf"):
        load_image(np.array([[0.5, np.nan]], np.float32))
    with pytest.raises(ImageError, match="dtype int32; use one of uint8, uint16"):
        load_image(np.zeros((2, 2), np.int32))
    with pytest.raises(ImageError, match="channel count 2"):
        load_image(np.zeros((2, 2, 2), np.uint8))
    for shape in [(4,), (1, 2, 2, 3)]:
        with pytest.raises(ImageError, match="HxW, HxWx3 or HxWx4"):
            load_image(np.zeros(shape, np.uint8))
    with pytest.raises(ImageError, match="pass a path"):
        load_image(123)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- PFM

@pytest.mark.parametrize("shape", [(3, 4), (3, 4, 3)])
def test_pfm_round_trip(tmp_path: Path, shape: tuple[int, ...]) -> None:
    data = np.random.default_rng(1).normal(size=shape).astype(np.float32)
    write_pfm(tmp_path / "d.pfm", data)
    raw = (tmp_path / "d.pfm").read_bytes()
    assert raw.startswith(b"PF\n4 3\n-1.0\n" if len(shape) == 3 else b"Pf\n4 3\n-1.0\n")
    assert np.array_equal(read_pfm(tmp_path / "d.pfm"), data)


def test_read_pfm_big_endian_bottom_row_first(tmp_path: Path) -> None:
    # 2x3 image; the file stores the bottom row (4, 5, 6) first, big-endian because scale > 0.
    body = struct.pack(">6f", 4, 5, 6, 1, 2, 3)
    (tmp_path / "be.pfm").write_bytes(b"Pf\n3 2\n1.0\n" + body)
    assert read_pfm(tmp_path / "be.pfm").tolist() == [[1, 2, 3], [4, 5, 6]]


def test_read_pfm_errors(tmp_path: Path) -> None:
    (tmp_path / "trunc.pfm").write_bytes(b"Pf\n3 2\n-1.0\n" + bytes(8))
    with pytest.raises(ImageError, match="truncated"):
        read_pfm(tmp_path / "trunc.pfm")
    (tmp_path / "nope.pfm").write_bytes(b"P6\n3 2\n255\n")
    with pytest.raises(ImageError, match="not a PFM file"):
        read_pfm(tmp_path / "nope.pfm")


# --------------------------------------------------------------------------- KITTI PNG

def test_kitti_write_encoding_and_read(tmp_path: Path) -> None:
    disp = np.array([[0.0, 1.5, np.nan], [-2.0, 300.0, 10.0 / 256]], np.float32)
    write_kitti_disparity(tmp_path / "k.png", disp)
    raw = cv2.imread(str(tmp_path / "k.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw.tolist() == [[0, 384, 0], [0, 65535, 10]]
    d, valid = read_kitti_disparity(tmp_path / "k.png")
    assert valid.tolist() == [[False, True, False], [False, True, True]]
    assert d.dtype == np.float32 and np.allclose(d, [[0, 1.5, 0], [0, 65535 / 256, 10 / 256]])


def test_kitti_valid_argument_and_bad_file(tmp_path: Path) -> None:
    write_kitti_disparity(tmp_path / "k.png", np.full((2, 2), 4.0), valid=np.eye(2, dtype=bool))
    assert read_kitti_disparity(tmp_path / "k.png")[1].tolist() == [[True, False], [False, True]]
    save_image(tmp_path / "rgb.png", np.zeros((2, 2, 3), np.uint8))
    with pytest.raises(ImageError, match="16-bit single-channel"):
        read_kitti_disparity(tmp_path / "rgb.png")


# --------------------------------------------------------------------------- dispatch

@pytest.mark.parametrize("ext", [".pfm", ".png", ".npy"])
def test_disparity_round_trip_by_extension(tmp_path: Path, ext: str) -> None:
    disp = np.array([[1.25, 2.5, np.inf], [0.0, 80.0, np.nan]], np.float32)
    write_disparity(tmp_path / f"d{ext}", disp)
    d, valid = read_disparity(tmp_path / f"d{ext}")
    assert valid.tolist() == [[True, True, False], [False, True, False]]
    assert d.tolist() == [[1.25, 2.5, 0.0], [0.0, 80.0, 0.0]]


def test_disparity_errors(tmp_path: Path) -> None:
    with pytest.raises(ImageError, match=r"extension '\.tif'.*\.pfm, \.png, \.npy"):
        write_disparity(tmp_path / "d.tif", np.ones((2, 2)))
    with pytest.raises(ImageError, match=r"extension '\.exr'"):
        read_disparity(tmp_path / "d.exr")
    with pytest.raises(ImageError, match="HxW disparity map, got shape"):
        write_disparity(tmp_path / "d.pfm", np.ones((1, 1, 2, 2)))
    np.save(tmp_path / "rgb.npy", np.ones((2, 2, 3), np.float32))
    with pytest.raises(ImageError, match="must be HxW"):
        read_disparity(tmp_path / "rgb.npy")
    (tmp_path / "bad.npy").write_bytes(b"junk")
    with pytest.raises(ImageError, match="cannot read .*bad.npy as a numpy array"):
        read_disparity(tmp_path / "bad.npy")


# --------------------------------------------------------------------------- save_image

def test_save_image_formats_and_errors(tmp_path: Path) -> None:
    rgb = np.zeros((8, 8, 3), np.uint8)
    rgb[:, :4] = (255, 0, 0)
    save_image(tmp_path / "a.jpg", rgb)
    assert Image.open(tmp_path / "a.jpg").format == "JPEG"
    back = load_image(tmp_path / "a.jpg")           # lossy: compare away from the red/black edge
    assert np.abs(back[:, :2] - rgb[:, :2]).max() < 10 and np.abs(back[:, 6:] - rgb[:, 6:]).max() < 10
    with pytest.raises(ImageError, match=r"unknown image extension.*\.png"):
        save_image(tmp_path / "a.xyz", rgb)
    with pytest.raises(ImageError, match="uint8 HxWx3"):
        save_image(tmp_path / "a.png", rgb.astype(np.float32))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.jpg"]
