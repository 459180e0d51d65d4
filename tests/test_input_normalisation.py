"""Both views of a pair reach the network in one channel layout and one value range."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from PIL import Image

from litematch_sdk import StereoMatcher
from litematch_sdk.io import ImageError, load_image
from litematch_sdk.io.stereo_input import is_grey, load_pair, peek_size


class RecordingBackend:
    """Returns a constant disparity and keeps the (1,3,H,W) inputs it was given."""

    pad_multiple, min_side, fixed_size = 32, 32, None

    def __init__(self) -> None:
        self.inputs: list[tuple[np.ndarray, np.ndarray]] = []

    def run(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.inputs.append((left, right))
        shape = (1, 1, *left.shape[2:])
        return np.full(shape, 2.0, np.float32), np.full(shape, 0.5, np.float32)

    def describe(self) -> dict[str, Any]:
        return {"backend": "recording", "device": "cpu", "variant": "base"}


def recording() -> tuple[StereoMatcher, RecordingBackend]:
    backend = RecordingBackend()
    return StereoMatcher.from_backend(backend, model="recording"), backend


def colour(h: int = 40, w: int = 48, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


def luma(rgb: np.ndarray) -> np.ndarray:
    """ITU-R BT.601 luma, the hand formula."""
    x = rgb.astype(np.float64)
    return 0.299 * x[..., 0] + 0.587 * x[..., 1] + 0.114 * x[..., 2]


# --------------------------------------------------------------------------- item 3: grey with colour

def test_a_grey_view_turns_the_colour_view_grey() -> None:
    rgb = colour()
    grey = np.rint(luma(colour(seed=1))).astype(np.uint8)            # HxW grey left
    left, right = load_pair(grey, rgb)
    assert left.shape == right.shape == (40, 48, 3)
    np.testing.assert_array_equal(left, np.repeat(grey[:, :, None].astype(np.float32), 3, axis=2))
    assert is_grey(right)
    np.testing.assert_allclose(right[..., 0], luma(rgb), atol=1e-3)
    # the same with the sides swapped, and with grey stored as three equal channels
    left2, right2 = load_pair(rgb, np.repeat(grey[:, :, None], 3, axis=2))
    np.testing.assert_allclose(left2[..., 0], luma(rgb), atol=1e-3)
    np.testing.assert_array_equal(right2, left)


def test_the_network_gets_grey_for_both_views_when_one_is_grey(tmp_path: Path) -> None:
    matcher, backend = recording()
    rgb = colour()
    cv2.imwrite(str(tmp_path / "grey.png"), np.rint(luma(rgb)).astype(np.uint8))      # a 1-channel PNG
    matcher.predict(tmp_path / "grey.png", rgb)
    left, right = backend.inputs[-1]
    for view in (left, right):
        np.testing.assert_array_equal(view[0, 0], view[0, 1])
        np.testing.assert_array_equal(view[0, 0], view[0, 2])
    assert np.abs(left[0, 0, :40, :48] - right[0, 0, :40, :48]).max() <= 0.5      # the same picture, rounded


def test_two_colour_views_stay_colour() -> None:
    left, right = load_pair(colour(seed=2), colour(seed=3))
    np.testing.assert_array_equal(left, colour(seed=2).astype(np.float32))
    np.testing.assert_array_equal(right, colour(seed=3).astype(np.float32))


# --------------------------------------------------------------------------- item 4: value range per pair

def test_one_pixel_just_above_one_does_not_flip_its_view_to_0_255() -> None:
    rng = np.random.default_rng(4)
    left, right = rng.random((40, 48, 3)), rng.random((40, 48, 3))
    right[5, 5, 0] = 1.0001
    l_img, r_img = load_pair(left, right)
    np.testing.assert_allclose(l_img, left * 255, rtol=1e-6)
    assert r_img[5, 5, 0] == 255.0
    np.testing.assert_allclose(r_img[6:], right[6:] * 255, rtol=1e-6)


def test_a_pair_in_two_ranges_is_refused_with_the_fix() -> None:
    rng = np.random.default_rng(5)
    left, right = rng.random((40, 48, 3)) * 0.9, rng.random((40, 48, 3)) * 0.9
    right[0, 0, 0] = 1.5
    with pytest.raises(ImageError, match=r"left view looks like 0\.\.1 .* right view like 0\.\.255 .*"
                                         r"value_range=\(0, 1\)"):
        load_pair(left, right)
    l_img, r_img = load_pair(left, right, value_range=(0, 255))      # the caller says which
    np.testing.assert_allclose(l_img, left, rtol=1e-6)


def test_negative_input_is_refused_not_clipped_and_value_range_maps_it() -> None:
    signed = np.array([[-1.0, 0.0, 1.0]] * 32, np.float32)
    with pytest.raises(ImageError, match=r"negative values \(min -1\).*value_range=\(-1, 1\)"):
        load_pair(signed, signed)
    left, _ = load_pair(signed, signed, value_range=(-1, 1))
    np.testing.assert_allclose(left[0, :, 0], [0.0, 127.5, 255.0])
    with pytest.raises(ImageError, match=r"values -1\.\.1 lie outside value_range \(0, 1\)"):
        load_pair(signed, signed, value_range=(0, 1))
    with pytest.raises(ImageError, match="low < high"):
        load_pair(signed, signed, value_range=(1, 1))


def test_value_range_reaches_predict_and_covers_integer_data() -> None:
    matcher, backend = recording()
    twelve_bit = np.full((40, 48), 4095, np.uint16)
    matcher.predict(twelve_bit, twelve_bit, value_range=(0, 4095))
    assert backend.inputs[-1][0].max() == 255.0
    matcher.predict(twelve_bit, twelve_bit)                            # uint16 without a range: 0..65535
    np.testing.assert_allclose(backend.inputs[-1][0].max(), 4095 * 255 / 65535, rtol=1e-6)


# --------------------------------------------------------------------------- item 5: PIL 16-bit modes

def test_pil_mode_I_and_I16_read_by_their_16_bit_range(tmp_path: Path) -> None:
    values = (np.arange(40 * 48).reshape(40, 48) * 34).astype(np.uint16)     # up to 65246
    cv2.imwrite(str(tmp_path / "d16.png"), values)
    from_file = load_image(tmp_path / "d16.png")
    opened = Image.open(tmp_path / "d16.png")
    assert opened.mode == "I;16"
    as_i = opened.convert("I")
    assert as_i.mode == "I"
    np.testing.assert_allclose(from_file[..., 0], values * (255 / 65535), rtol=1e-6)
    for img in (opened, as_i):
        np.testing.assert_array_equal(load_image(img), from_file)
    assert load_image(as_i).min() == 0.0                    # was blank white: clipped to 255 everywhere


def test_pil_mode_I_beyond_16_bits_is_refused() -> None:
    img = Image.fromarray(np.array([[0, 70000]], np.int32), mode="I")
    with pytest.raises(ImageError, match="outside the 16-bit range 0..65535"):
        load_image(img)


def test_peek_size_reads_headers_only(tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "a.png"), colour(33, 45))
    cv2.imwrite(str(tmp_path / "a.jpg"), colour(33, 45))
    assert peek_size(tmp_path / "a.png") == peek_size(tmp_path / "a.jpg") == (33, 45)
    assert peek_size(colour(7, 9)) == (7, 9) and peek_size(Image.new("RGB", (9, 7))) == (7, 9)
    (tmp_path / "bad.png").write_bytes(b"junk")
    assert peek_size(tmp_path / "bad.png") is None and peek_size(tmp_path / "none.png") is None
