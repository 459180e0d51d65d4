"""The full-resolution census local search: it finds a true shift near a wrong disparity, abstains
where there is nothing to match, and runs as a predict option."""
import numpy as np
import pytest

from litematch_sdk.runtime.local_search import census, local_search


def textured_pair(shift: float, h: int = 48, w: int = 96, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A random texture and its view `shift` px to the right (x_right = x_left - shift), sub-pixel by lerp."""
    rng = np.random.default_rng(seed)
    right = rng.uniform(0, 255, (h, w + 16)).astype(np.float32)
    right = (right + np.roll(right, 1, 1) + np.roll(right, 1, 0)) / 3           # a little spatial correlation
    cols = np.arange(w) - shift + 8
    lo = np.floor(cols).astype(int)
    frac = (cols - lo).astype(np.float32)
    left = right[:, lo] * (1 - frac) + right[:, lo + 1] * frac
    return left, right[:, 8:w + 8]


def test_census_bits_say_which_neighbours_are_brighter():
    grey = np.zeros((7, 7), np.float32)
    grey[3, 4] = 10                                   # the right neighbour of the centre is brighter
    code = census(grey)[3, 3]
    assert bin(int(code)).count("1") == 1
    assert census(np.full((9, 9), 5, np.float32)).max() == 0


@pytest.mark.parametrize("shift", [6.0, 6.3])
def test_a_disparity_three_px_off_is_snapped_to_the_true_shift(shift: float):
    left, right = textured_pair(shift)
    wrong = np.full(left.shape, shift + 3, np.float32)
    refined, report = local_search(left, right, wrong)
    inner = (slice(6, -6), slice(20, -6))             # away from the borders, where views do not overlap
    assert np.median(np.abs(refined[inner] - shift)) < 0.25
    assert np.abs(wrong[inner] - shift).min() == 3
    assert report.replaced > 0.5 and report.radius == 4


def test_flat_regions_keep_the_network_disparity():
    flat = np.full((40, 80), 128, np.float32)
    disp = np.full(flat.shape, 5.5, np.float32)
    refined, report = local_search(flat, flat, disp)
    assert np.array_equal(refined, disp) and report.replaced == 0


def test_non_finite_pixels_stay_and_bad_arguments_are_named():
    left, right = textured_pair(4.0)
    disp = np.full(left.shape, 4.0, np.float32)
    disp[10, 30] = np.nan
    refined, _ = local_search(left, right, disp)
    assert np.isnan(refined[10, 30]) and np.isfinite(np.delete(refined.ravel(), 10 * 96 + 30)).all()
    with pytest.raises(ValueError, match="same size"):
        local_search(left, right[:, :-1], disp)
    with pytest.raises(ValueError, match="radius"):
        local_search(left, right, disp, radius=0)


def test_the_option_refines_and_reports_in_the_metadata(tiny_ckpt):
    from litematch_sdk import StereoMatcher
    from litematch_sdk.runtime.options import PredictOptions

    left, right = textured_pair(5.0, h=64, w=128)
    rgb = [np.repeat(v[..., None], 3, axis=2) for v in (left, right)]
    matcher = StereoMatcher(str(tiny_ckpt), backend="torch")
    plain = matcher.predict(*rgb)
    searched = matcher.predict(*rgb, PredictOptions(local_search=True))
    assert not PredictOptions().local_search and not PredictOptions(local_search=True).batchable
    meta = searched.metadata["local_search"]
    assert 0 < meta["replaced"] <= 1 and "local_search" in searched.metadata["latency_ms"]
    assert not np.array_equal(plain.disparity, searched.disparity)
    assert "local_search" not in plain.metadata
