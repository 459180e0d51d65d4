import numpy as np
import pytest

from litematch_sdk.core import config
from litematch_sdk.runtime.preprocess import (
    Plan,
    from_network,
    make_plan,
    pad_edge,
    padded_size,
    resize,
    resize_factor,
    to_network,
)

M, S = config.PAD_MULTIPLE, config.MIN_SIDE


def test_padded_size_rounds_up_to_the_multiple():
    assert padded_size((61, 93), 32, 32) == (64, 96)
    assert padded_size((64, 96), 32, 32) == (64, 96)
    assert padded_size((65, 97), 32, 32) == (96, 128)
    assert padded_size((20, 100), 32, 64) == (64, 128)


def test_pad_edge_replicates_right_and_bottom_and_crops_back_exactly():
    img = np.random.default_rng(0).random((61, 93, 3)).astype(np.float32)
    padded = pad_edge(img, (64, 96))
    assert padded.shape == (64, 96, 3)
    np.testing.assert_array_equal(padded[:61, :93], img)
    np.testing.assert_array_equal(padded[61:, :93], np.broadcast_to(img[-1:], (3, 93, 3)))
    np.testing.assert_array_equal(padded[:61, 93:], np.broadcast_to(img[:, -1:], (61, 3, 3)))
    np.testing.assert_array_equal(padded[61:, 93:], np.broadcast_to(img[-1, -1], (3, 3, 3)))


def test_pad_edge_refuses_a_smaller_target():
    with pytest.raises(ValueError, match="cannot pad"):
        pad_edge(np.zeros((40, 40)), (32, 64))


def test_network_round_trip_is_exact_without_scaling():
    img = np.random.default_rng(1).random((61, 93, 3)).astype(np.float32) * 255
    plan = make_plan((61, 93), multiple=M, min_side=S)
    assert plan == Plan((61, 93), (61, 93), (64, 96))
    x = to_network(img, plan)
    assert x.shape == (1, 3, 64, 96) and x.dtype == np.float32 and x.flags.c_contiguous
    np.testing.assert_array_equal(x[0, 1, :61, :93], img[:, :, 1])
    for c in range(3):      # channel c of the network input, cropped, is channel c of the image
        np.testing.assert_array_equal(from_network(x[:, c:c + 1], plan, disparity=True), img[:, :, c])


def test_disparity_is_rescaled_to_input_pixels():
    plan = make_plan((64, 96), multiple=M, min_side=S, scale=0.5)
    assert plan.net_size == (32, 48) and plan.padded_size == (32, 64) and plan.scale == 0.5
    out = np.full((1, 1, 32, 64), 10.0, np.float32)
    disp = from_network(out, plan, disparity=True)
    assert disp.shape == (64, 96)
    np.testing.assert_allclose(disp, 20.0, rtol=1e-6)
    np.testing.assert_allclose(from_network(out, plan, disparity=False), 10.0, rtol=1e-6)


def test_max_side_only_shrinks():
    assert resize_factor((100, 400), max_side=200) == 0.5
    assert resize_factor((100, 400), max_side=800) == 1.0
    assert make_plan((100, 400), multiple=M, min_side=S, max_side=200).net_size == (50, 200)
    assert resize_factor((100, 400), scale=2.0) == 2.0


@pytest.mark.parametrize("kw, msg", [
    ({"scale": 0.5, "max_side": 10}, "either scale or max_side"),
    ({"scale": 0.0}, "scale must be a positive"),
    ({"scale": float("nan")}, "scale must be a positive"),
    ({"max_side": 0}, "max_side must be a positive"),
])
def test_bad_resize_arguments(kw, msg):
    with pytest.raises(ValueError, match=msg):
        resize_factor((64, 96), **kw)


def test_too_small_images_are_refused_before_and_after_resizing():
    with pytest.raises(ValueError, match=r"image is 93x31 \(WxH\) but each side must be at least 32 px"):
        make_plan((31, 93), multiple=M, min_side=S)
    with pytest.raises(ValueError, match="below the minimum side of 32 px"):
        make_plan((61, 93), multiple=M, min_side=S, scale=0.5)


def test_fixed_size_pads_up_or_refuses():
    assert make_plan((61, 93), multiple=M, min_side=S, fixed=(64, 128)).padded_size == (64, 128)
    with pytest.raises(ValueError, match="fixed size of 128x64"):
        make_plan((65, 93), multiple=M, min_side=S, fixed=(64, 128))


def test_resize_uses_area_when_shrinking():
    img = np.zeros((4, 4), np.float32)
    img[:2, :2] = 4.0
    np.testing.assert_array_equal(resize(img, (2, 2)), [[4.0, 0.0], [0.0, 0.0]])
    assert resize(img, (8, 8)).shape == (8, 8)


def test_from_network_checks_the_shape():
    plan = make_plan((64, 96), multiple=M, min_side=S)
    with pytest.raises(ValueError, match=r"expected \(1, 1, 64, 96\)"):
        from_network(np.zeros((1, 1, 64, 64), np.float32), plan, disparity=True)


def test_a_scale_that_overflows_is_a_clear_error():
    """scale=1e308 made the network sides infinite: an OverflowError traceback (a 500 in serve)."""
    with pytest.raises(ValueError, match=r"by 1e\+308 gives sides over 1048576 px; use a smaller scale"):
        make_plan((64, 96), multiple=32, min_side=32, scale=1e308)
