"""Opt-in scene features: deterministic, exact ground truth, and planar scenes unchanged."""
import hashlib

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from litematch_sdk.cli import main
from litematch_sdk.data import scenes as sc
from litematch_sdk.data.scenes import FEATURES, SceneSpec
from litematch_sdk.data.synthetic import HELDOUT_SEED_BASE, _make_layers, render_pair

#: sha256 (first 16 hex) of left, right, disp, valid, noc rendered by the generator before scene features.
OLD_HASHES = {(0, 64, 128, True): "26e44d115378bd93", (7, 64, 128, False): "f7f843094a81831d",
              (HELDOUT_SEED_BASE, 64, 128, True): "7dccae758afd3fce",
              (HELDOUT_SEED_BASE + 3, 96, 192, True): "03afb2ace515a51d"}


def _hash(s) -> str:
    m = hashlib.sha256()
    for k in ("left", "right", "disp", "valid", "noc"):
        m.update(np.ascontiguousarray(getattr(s, k)).tobytes())
    return m.hexdigest()[:16]


def _warp_error(s, offset: float = 0.0) -> float:
    h, w = s.disp.shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    warped = cv2.remap(s.right.astype(np.float32), xs - s.disp - offset, ys, cv2.INTER_LINEAR)
    interior = s.noc & (xs - s.disp > 1)
    return float(np.abs(warped - s.left.astype(np.float32)).mean(-1)[interior].mean())


@pytest.mark.parametrize("key", list(OLD_HASHES))
def test_planar_default_is_byte_identical_to_the_old_generator(key):
    seed, h, w, photometric = key
    assert _hash(render_pair(seed, h, w, photometric=photometric)) == OLD_HASHES[key]
    assert _hash(render_pair(seed, h, w, photometric=photometric, scenes="planar")) == OLD_HASHES[key]


def test_spec_parsing_presets_and_errors():
    assert str(SceneSpec.parse("planar")) == "planar" and str(SceneSpec.parse(None)) == "planar"
    assert str(SceneSpec.parse("thin, curved")) == "curved,thin"
    assert SceneSpec.parse("all").features == set(FEATURES)
    assert str(SceneSpec.parse("geometry,camera")) == str(SceneSpec.parse("all"))
    with pytest.raises(ValueError, match="unknown scene feature 'bogus'.*curved.*misalign"):
        SceneSpec.parse("curved,bogus")


@pytest.mark.parametrize("feature", [*FEATURES, "all"])
def test_each_feature_is_deterministic_and_changes_the_pair(feature):
    a, b = render_pair(5, 64, 128, scenes=feature), render_pair(5, 64, 128, scenes=feature)
    assert all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ("left", "right", "disp", "valid", "noc"))
    assert a.left.shape == (64, 128, 3) and a.disp.dtype == np.float32 and a.valid.any()
    assert (a.disp[a.valid] >= 0).all() and (a.disp[a.valid] < 192).all()
    assert _hash(a) != _hash(render_pair(5, 64, 128))


@pytest.mark.parametrize("feature", ["curved", "crowd", "thin", "jumps", "flat", "repeat", "scale", "geometry"])
def test_ground_truth_warps_right_onto_left(feature):
    errs = [_warp_error(render_pair(seed, 64, 128, photometric=False, scenes=feature)) for seed in (11, 12)]
    shifted = _warp_error(render_pair(11, 64, 128, photometric=False, scenes=feature), 2.5)   # no period is 2.5 px
    assert max(errs) < 5.0 and errs[0] < 0.5 * shifted


def test_curved_layers_are_not_planar():
    def curved_share(spec):
        s = render_pair(3, 64, 128, photometric=False, scenes=spec)
        d2 = np.abs(np.diff(s.disp.astype(np.float64), 2, axis=1))
        inside = s.valid[:, 2:] & s.valid[:, :-2] & (d2 < 0.1)          # within one surface
        return ((d2 > 1e-3) & inside).sum() / inside.sum()
    assert curved_share("planar") < 0.01 and curved_share("curved") > 0.1


def test_curved_right_coords_invert_the_warp():
    rng = np.random.default_rng(0)
    dmap = 10 + sc.curved_field(rng, 8, 80, 6.0, 40, 4)
    assert np.abs(np.diff(dmap, axis=1)).max() <= sc.MAX_CURVE_SLOPE + 1e-9
    x_l = sc.curved_right_coords(dmap, 64)
    ok = x_l >= 0
    rows = np.broadcast_to(np.arange(8)[:, None], x_l.shape)
    d = np.array([np.interp(x_l[y], np.arange(80), dmap[y]) for y in range(8)])
    assert ok.mean() > 0.8 and np.abs((x_l - d) - np.arange(64))[ok].max() < 1e-9 and rows.shape == x_l.shape


def test_crowd_and_thin_add_layers():
    def count(spec):
        spec = SceneSpec.parse(spec)
        return len(_make_layers(np.random.default_rng(4), 64, 128, 192.0, None, spec, sc.stream(4, "geometry"))[0])
    assert count("crowd") >= count("planar") + 15 and count("thin") > count("planar")


def test_jumps_put_foreground_far_in_front():
    spans = [np.ptp(render_pair(s, 64, 128, scenes=sp).disp) for s in range(4) for sp in ("planar", "jumps")]
    assert np.mean(spans[1::2]) > 2 * np.mean(spans[0::2])


def test_misalign_shifts_the_right_view_by_the_drawn_amount():
    plain = render_pair(8, 64, 128, photometric=False)
    moved = render_pair(8, 64, 128, photometric=False, scenes="misalign")
    assert np.array_equal(plain.left, moved.left) and np.array_equal(plain.disp, moved.disp)
    _, dy, tilt = sc.misalign(sc.stream(8, "misalign"), plain.right.astype(np.float32))
    assert 0 < abs(dy) <= 0.4 and abs(tilt) * 64 <= 0.1

    def error(shift):
        ys, xs = np.mgrid[0:64, 0:128].astype(np.float32)
        ref = cv2.remap(plain.right.astype(np.float32), xs, (ys + shift + tilt * (xs - 64)).astype(np.float32),
                        cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
        return np.abs(ref - moved.right)[2:-2].mean()
    best = min(np.linspace(-0.5, 0.5, 21), key=error)
    assert abs(best - dy) <= 0.05 and error(dy) < 0.5 * error(-dy)


def test_scale_resizes_disparity_consistently():
    sx, sy = sc.draw_scale(sc.stream(9, "scale"))
    assert 2 ** -0.4 <= sx <= 2 ** 0.6 and 2 ** -0.4 <= sy <= 2 ** 0.6
    s = render_pair(9, 64, 128, photometric=False, scenes="scale")
    assert s.disp.shape == (64, 128) and s.valid.mean() > 0.5 and (s.noc <= s.valid).all()
    # halving a planar render: each kept pixel is half the mean of its 2x2 source block
    src = render_pair(2, 64, 128, photometric=False)
    ids = np.zeros((64, 128), np.int32)
    (_,), disp, (valid,) = sc.rescale([src.left.astype(np.float32)], src.disp, [src.valid], ids, 32, 64)
    block = src.disp.reshape(32, 2, 64, 2).mean((1, 3))
    assert valid[1:-1, 1:-1].all() and np.allclose(disp[valid], 0.5 * block[valid], atol=1e-4)


def test_train_cli_rejects_an_unknown_scene_feature():
    r = CliRunner().invoke(main, ["train", "--stage", "1", "--scenes", "bogus"])
    assert r.exit_code != 0 and "unknown scene feature 'bogus'" in r.output and "curved" in r.output
