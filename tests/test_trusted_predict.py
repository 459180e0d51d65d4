"""predict(..., rig=, lr_check=, min_confidence=, speckle_size=) end to end: an oracle backend that
returns the exact disparity of a toy scene for either view, and a small random-init model."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import torch

from litematch_sdk import StereoMatcher
from litematch_sdk.camera import StereoRig
from litematch_sdk.core import config
from litematch_sdk.geometry.pointcloud import disparity_to_depth

pytestmark = [pytest.mark.filterwarnings("ignore:LiteMatch is running with UNTRAINED"),
              pytest.mark.usefixtures("isolated_home")]
H, W = 64, 96                        # multiples of the pad multiple: the network sees the images as they are
F, B, DOFFS = 80.0, 0.25, 2.0


class OracleBackend:
    """Returns the toy scene's exact disparity of whichever view is the network's left input.

    Left view: background d=4, a band at columns [40, 60) with d=12. The mirrored pair's left
    input is the flipped right view, whose disparity is the flipped right-view disparity.
    """

    pad_multiple = config.PAD_MULTIPLE
    min_side = config.MIN_SIDE
    fixed_size = None

    def __init__(self, left: np.ndarray, right: np.ndarray):
        dl = np.full((H, W), 4.0, np.float32)
        dl[:, 40:60] = 12.0
        dr = np.full((H, W), 4.0, np.float32)
        dr[:, 28:48] = 12.0
        self.answers = {self._key(left): dl, self._key(np.ascontiguousarray(right[:, ::-1])): dr[:, ::-1].copy()}
        self.calls = 0

    @staticmethod
    def _key(img: np.ndarray) -> bytes:
        return np.rint(np.asarray(img, np.float32)[..., 0]).astype(np.uint8).tobytes()

    def run(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.calls += 1
        disp = self.answers[self._key(left[0].transpose(1, 2, 0))]
        return disp[None, None], np.full((1, 1, H, W), 0.8, np.float32)

    def describe(self) -> dict[str, Any]:
        return {"backend": "oracle", "device": "cpu"}


def images(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return tuple(rng.integers(0, 256, (H, W, 3), dtype=np.uint8) for _ in range(2))     # type: ignore[return-value]


def rectified_rig() -> StereoRig:
    k1 = np.array([[F, 0, 47.5], [0, F, 31.5], [0, 0, 1]])
    k2 = k1 + [[0, 0, DOFFS], [0, 0, 0], [0, 0, 0]]
    return StereoRig(k1, [], k2, [], np.eye(3), [-B, 0, 0], size=(W, H), rectified=True)


def test_lr_check_through_predict_marks_the_occlusion_of_the_mirrored_run() -> None:
    left, right = images()
    oracle = OracleBackend(left, right)
    res = StereoMatcher.from_backend(oracle, model="oracle").predict(left, right, lr_check=1.0)
    assert oracle.calls == 2                                        # the pair and the mirrored pair
    bad_columns = np.flatnonzero(~res.valid.all(axis=0))
    np.testing.assert_array_equal(bad_columns, [*range(0, 4), *range(32, 40)])   # off-image, occluded band
    assert res.metadata["validity"]["kept"]["lr_check"] == pytest.approx(1 - 12 / W)
    np.testing.assert_array_equal(res.image, left)


def test_a_rectified_rig_gives_metric_depth_and_points_without_arguments(tmp_path: Path) -> None:
    left, right = images(1)
    rig = rectified_rig()
    res = StereoMatcher.from_backend(OracleBackend(left, right), model="oracle").predict(left, right, rig=rig,
                                                                                        min_confidence=0.5)
    assert res.rectification is rig.rectification((W, H)) and res.metadata["rig"]["rectified"]
    depth = res.to_depth()
    want = F * B / (res.disparity + DOFFS)                          # 80 * 0.25 / (4 + 2) and / (12 + 2)
    np.testing.assert_allclose(depth, want, rtol=1e-6)
    np.testing.assert_allclose(depth[0, [0, 45]], [20 / 6, 20 / 14], rtol=1e-6)
    np.testing.assert_array_equal(res.to_depth(max_depth=2.0) <= 2.0, np.isfinite(res.to_depth(max_depth=2.0)))
    assert np.isfinite(res.to_depth(max_depth=2.0)).sum() == H * 20
    cloud = res.to_points(max_depth=2.0)
    assert len(cloud.points) == H * 20 and cloud.mask[:, 40:60].all()
    np.testing.assert_allclose(cloud.points[:, 2], 20 / 14, rtol=1e-6)
    np.testing.assert_array_equal(cloud.colors, left[cloud.mask])
    x0 = (40 - 47.5) * (20 / 14) / F                                # X of column 40 by the pinhole model
    np.testing.assert_allclose(cloud.points[0, 0], x0, rtol=1e-5)
    path = cloud.save(tmp_path / "cloud.ply")
    assert b"element vertex 1280" in path.read_bytes()[:200]


def test_depth_with_explicit_calibration_matches_the_geometry_function() -> None:
    left, right = images(2)
    res = StereoMatcher.from_backend(OracleBackend(left, right), model="oracle").predict(left, right)
    np.testing.assert_array_equal(res.to_depth(F, B, doffs=DOFFS), disparity_to_depth(res.disparity, F, B, DOFFS))
    with pytest.raises(ValueError, match="no camera geometry"):
        res.to_points()
    with pytest.raises(ValueError, match="give fx and baseline together"):
        res.to_depth(F)


def test_a_raw_rig_rectifies_before_the_network_with_a_random_model() -> None:
    k = np.array([[90.0, 0, 47.0], [0, 90.0, 32.0], [0, 0, 1]])
    rig = StereoRig(k, [-0.05, 0.01, 0, 0, 0], k, [-0.04, 0.0, 0, 0, 0], cv2.Rodrigues(np.array([0.0, 0.02, 0.01]))[0],
                    [-0.1, 0.0, 0.001], size=(W, H))
    left, right = images(3)
    torch.manual_seed(0)
    matcher = StereoMatcher("base", backend="torch", random_init=True)
    res = matcher.predict(left, right, rig=rig, lr_check=2.0, speckle_size=20)
    want_left, _ = rig.rectify(left, right)
    np.testing.assert_array_equal(res.image, want_left)
    float_views = rig.rectification((W, H)).remap(left.astype(np.float32), right.astype(np.float32))
    plain = matcher.predict(*float_views, value_range=(0, 255))     # rectified without rounding to uint8
    np.testing.assert_allclose(res.disparity, plain.disparity, atol=1e-4)     # the same network input
    assert not (res.valid & ~plain.valid).any()                     # filters only remove pixels
    kept = res.metadata["validity"]["kept"]
    assert list(kept) == ["disparity>0", "lr_check", "speckle"] and kept["speckle"] <= kept["lr_check"]
    assert res.metadata["random_init"] is True


def test_a_filter_that_removes_nothing_changes_no_disparity_of_a_uint16_pair(tiny_ckpt: Path) -> None:
    """The filtered path decoded the pair itself and rounded it to uint8, moving a uint16
    pair's disparities by up to 0.1 px; now predict has one input path."""
    rng = np.random.default_rng(5)
    left = rng.integers(0, 65536, (64, 96, 3), dtype=np.uint16)
    right = np.roll(left, -3, axis=1)
    matcher = StereoMatcher(tiny_ckpt, backend="torch")
    plain, filtered = matcher.predict(left, right), matcher.predict(left, right, min_confidence=0.0)
    np.testing.assert_array_equal(filtered.disparity, plain.disparity)
    np.testing.assert_array_equal(filtered.valid, plain.valid)
    assert filtered.metadata["validity"]["kept"]


def test_the_filtered_path_checks_memory_from_the_headers_first(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                 tiny_ckpt: Path) -> None:
    from litematch_sdk.runtime.memory import LIMIT_ENV, MemoryLimitError

    left, right = images(4)
    for name, img in (("l.png", left), ("r.png", right)):
        cv2.imwrite(str(tmp_path / name), img)
    monkeypatch.setenv(LIMIT_ENV, "1")
    monkeypatch.setattr("litematch_sdk.runtime.matcher.load_pair", lambda *a, **k: pytest.fail("decoded first"))
    with pytest.raises(MemoryLimitError):
        StereoMatcher(tiny_ckpt, backend="torch").predict(tmp_path / "l.png", tmp_path / "r.png", lr_check=1.0)
