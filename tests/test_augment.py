from __future__ import annotations

import numpy as np
import pytest

from litematch_sdk.data.augment import (
    Augmenter,
    asymmetric_jitter,
    color_jitter,
    occlusion_patch,
    random_crop,
    symmetric_jitter,
)
from litematch_sdk.data.sample import StereoSample

H, W = 64, 128


def _sample(noc: bool = True) -> StereoSample:
    """Every array encodes its pixel coordinates, so a crop's offset can be read back from it."""
    yy, xx = np.mgrid[0:H, 0:W]
    left = np.stack([yy, xx, np.full_like(xx, 7)], axis=-1).astype(np.uint8)
    right = np.stack([yy, xx, np.full_like(xx, 9)], axis=-1).astype(np.uint8)
    disp = (yy * 1000 + xx).astype(np.float32)
    return StereoSample(left=left, right=right, disp=disp, valid=(xx + yy) % 3 == 0,
                        noc=(xx % 2 == 0) if noc else None, name="coords")


@pytest.mark.parametrize("with_noc", [True, False])
def test_random_crop_is_consistent(with_noc: bool) -> None:
    s = _sample(with_noc)
    c = random_crop(s, 32, 48, np.random.default_rng(3))
    y, x = int(c.left[0, 0, 0]), int(c.left[0, 0, 1])
    window = np.s_[y:y + 32, x:x + 48]
    assert c.left.shape == c.right.shape == (32, 48, 3) and c.disp.shape == c.valid.shape == (32, 48)
    assert 0 <= y <= H - 32 and 0 <= x <= W - 48
    for name in ("left", "right", "disp", "valid"):
        assert np.array_equal(getattr(c, name), getattr(s, name)[window]), name
    assert (c.noc is None) if not with_noc else np.array_equal(c.noc, s.noc[window])
    assert c.name == "coords"


def test_random_crop_covers_offsets_and_full_size() -> None:
    rng = np.random.default_rng(0)
    offsets = {int(random_crop(_sample(), 60, 126, rng).disp[0, 0]) for _ in range(200)}
    assert offsets == {y * 1000 + x for y in range(5) for x in range(3)}
    full = random_crop(_sample(), H, W, rng)
    assert np.array_equal(full.disp, _sample().disp)
    with pytest.raises(ValueError, match="crop 65x128 does not fit sample 'coords' of size 64x128"):
        random_crop(_sample(), 65, 128, rng)


def _noise_image(seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (H, W, 3), dtype=np.uint8)


def test_color_jitter_range_and_identity() -> None:
    img = _noise_image()
    out = color_jitter(img, np.random.default_rng(1), brightness=0.9, contrast=0.9, saturation=0.9, gamma=(0.3, 3))
    assert out.dtype == np.uint8 and out.shape == img.shape and not np.array_equal(out, img)
    ident = color_jitter(img, np.random.default_rng(1), brightness=0, contrast=0, saturation=0, gamma=(1, 1))
    assert np.array_equal(ident, img)


def test_color_jitter_hand_computed_brightness() -> None:
    img = np.full((2, 2, 3), 100, np.uint8)
    rng = np.random.default_rng(5)
    b = np.random.default_rng(5).uniform(0.5, 1.5)
    out = color_jitter(img, rng, brightness=0.5, contrast=0.0, saturation=0.0, gamma=(1, 1))
    assert np.all(out == round(100 * b))


def test_color_jitter_errors() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match=r"brightness jitter must be in \[0, 1\), got 1.5"):
        color_jitter(_noise_image(), rng, brightness=1.5)
    with pytest.raises(ValueError, match="gamma range"):
        color_jitter(_noise_image(), rng, gamma=(1.2, 0.8))
    with pytest.raises(ValueError, match="uint8 HxWx3"):
        color_jitter(_noise_image().astype(np.float32), rng)


def test_symmetric_vs_asymmetric_jitter() -> None:
    img = _noise_image()
    left, right = symmetric_jitter(img, img.copy(), np.random.default_rng(2))
    assert np.array_equal(left, right) and not np.array_equal(left, img)
    left, right = asymmetric_jitter(img, img.copy(), np.random.default_rng(2))
    assert not np.array_equal(left, right)


def test_occlusion_patch_paints_mean_rectangles() -> None:
    img = _noise_image()
    out = occlusion_patch(img, np.random.default_rng(4), max_patches=1, size=(10, 20))
    mean = np.rint(img.reshape(-1, 3).mean(axis=0)).astype(np.uint8)
    changed = np.any(out != img, axis=-1)
    ys, xs = np.nonzero(changed)
    box = np.s_[ys.min():ys.max() + 1, xs.min():xs.max() + 1]
    assert 10 <= np.ptp(ys) + 1 <= 20 and 10 <= np.ptp(xs) + 1 <= 20
    assert np.all(out[box] == mean) and not np.array_equal(img, out)
    tiny = occlusion_patch(img[:8, :8], np.random.default_rng(4))          # patch clipped to the image
    assert np.all(tiny == np.rint(img[:8, :8].reshape(-1, 3).mean(axis=0)).astype(np.uint8))


def test_augmenter_is_deterministic_and_geometry_safe() -> None:
    s = _sample()
    a, b = Augmenter((32, 64), seed=11)(s), Augmenter((32, 64), seed=11)(s)
    for name in ("left", "right", "disp", "valid", "noc"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    c = Augmenter((32, 64), seed=np.random.default_rng(12))(s)
    assert not np.array_equal(a.left, c.left)
    y, x = divmod(int(a.disp[0, 0]), 1000)
    assert np.array_equal(a.disp, s.disp[y:y + 32, x:x + 64]) and np.array_equal(a.noc, s.noc[y:y + 32, x:x + 64])
    assert a.left.dtype == a.right.dtype == np.uint8
    plain = Augmenter(None, seed=0, occlusion_prob=0.0, brightness=0, contrast=0, saturation=0, gamma=(1, 1))(s)
    assert np.array_equal(plain.left, s.left) and np.array_equal(plain.right, s.right)
