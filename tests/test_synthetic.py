"""The procedural generator: deterministic, exact ground truth, held-out seeds disjoint."""
import cv2
import numpy as np

from litematch_sdk.data.synthetic import HELDOUT_SEED_BASE, heldout_set, render_pair


def test_deterministic_by_seed_and_varied_across_seeds():
    a, b, c = render_pair(5, 64, 128), render_pair(5, 64, 128), render_pair(6, 64, 128)
    assert np.array_equal(a.left, b.left) and np.array_equal(a.disp, b.disp)
    assert not np.array_equal(a.left, c.left)


def test_types_ranges_and_masks():
    s = render_pair(3, 64, 128)
    assert s.left.dtype == np.uint8 and s.left.shape == (64, 128, 3) and s.right.shape == (64, 128, 3)
    assert s.disp.dtype == np.float32 and (s.disp >= 0).all() and s.disp.max() < 192
    assert s.valid.all() and s.noc.dtype == bool and 0.5 < s.noc.mean() <= 1.0


def test_ground_truth_warps_right_onto_left():
    # Without photometric asymmetry, the right image sampled at x - d reproduces the left image
    # at non-occluded pixels (up to bilinear resampling); a disparity off by 3 px does not.
    s = render_pair(11, 96, 192, photometric=False)
    h, w = s.disp.shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)

    def err(disp):
        warped = cv2.remap(s.right.astype(np.float32), xs - disp, ys, cv2.INTER_LINEAR)
        interior = s.noc & (xs - disp > 1)
        return np.abs(warped - s.left.astype(np.float32)).mean(-1)[interior].mean()

    assert err(s.disp) < 3.0 and err(s.disp) < 0.3 * err(s.disp + 3.0)


def test_heldout_set_uses_reserved_seeds():
    held = heldout_set(2, 32, 64)
    assert held[0].name == f"synthetic-{HELDOUT_SEED_BASE}"
    assert np.array_equal(held[1].left, render_pair(HELDOUT_SEED_BASE + 1, 32, 64).left)
