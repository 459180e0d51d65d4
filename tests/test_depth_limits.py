"""Depth, PLY and /v1/depth keep a rig's measurable range by default (far = min(50 m, f·B / 0.5 px)),
say so in the metadata, and `litematch info --calib` reports the range in metres."""
from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from helpers import GatedBackend, rgb
from litematch_sdk import StereoMatcher
from litematch_sdk.camera import StereoRig
from litematch_sdk.cli import main
from litematch_sdk.geometry.depth_limits import depth_limits, kept_range
from litematch_sdk.runtime.options import PredictOptions


def test_limits_follow_the_rig() -> None:
    lim = depth_limits(700.0, 0.12, max_disparity_px=192)         # f·B = 84 m·px
    assert (lim.near, lim.far, lim.floor_px) == pytest.approx((84 / 192, 50.0, 84 / 50))
    small = depth_limits(300.0, 0.06, max_disparity_px=192)        # f·B = 18: 0.5 px is nearer than 50 m
    assert (small.far, small.floor_px) == pytest.approx((36.0, 0.5))
    mm = depth_limits(700.0, 120.0, unit="mm")                     # the same rig in millimetres
    assert (mm.far, mm.floor_px, mm.near) == pytest.approx((50_000.0, 84 / 50, None))
    doffs = depth_limits(80.0, 0.25, doffs=2.0)                    # d + doffs >= 0.5 px: far 40 m
    assert (doffs.far, doffs.floor_px) == pytest.approx((40.0, -1.5))


def one_px_result(fx: float = 700.0, baseline: float = 0.12):
    """A prediction of disparity 1 px everywhere through a rectified rig (f·B / 1 px = 84 m by default)."""
    backend = GatedBackend()
    backend.gate.set()
    matcher = StereoMatcher.from_backend(backend, model="ones")
    img = rgb(64, 96)
    return matcher.predict(img, img, PredictOptions(rig=StereoRig.rectified_pair(fx, baseline), local_search=False))


def test_disparities_below_the_floor_are_dropped_and_the_metadata_says_so() -> None:
    result = one_px_result()                                        # 84 m: beyond the 50 m far limit
    assert np.isfinite(result.to_depth()).all()                     # the raw API keeps everything
    lo, hi = kept_range(result, (None, None))
    assert (lo, hi) == (None, pytest.approx(50.0))
    kept = result.metadata["depth_limits"]
    assert kept["max_depth_from"] == "far limit" and kept["disparity_floor_px"] == pytest.approx(1.68)
    assert kept["near"] == pytest.approx(84 / 192) and kept["unit"] == "m"
    assert np.isnan(result.to_depth(min_depth=lo, max_depth=hi)).all()
    assert kept_range(result, (None, 100.0)) == (None, 100.0)      # the caller's own far limit wins
    assert result.metadata["depth_limits"]["max_depth_from"] == "max_depth"


def test_the_cli_ply_keeps_nothing_beyond_the_far_limit(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    img = rgb(64, 96, seed=3)
    cv2.imwrite("l.png", img)
    cv2.imwrite("r.png", np.roll(img, -2, axis=1))
    # f·B = 4000 m·px: every disparity under 80 px is past 50 m; the random model predicts small ones
    r = CliRunner().invoke(main, ["infer", "l.png", "r.png", "--random-weights", "-o", "d.png", "--raw", "d.pfm",
                                  "--fx", "8000", "--baseline", "0.5", "--depth", "depth.npy", "--ply", "c.ply"])
    assert r.exit_code == 0, r.output
    depth = np.load("depth.npy")
    assert np.nanmax(depth, initial=0) <= 50.0 and np.isnan(depth).any()
    assert "kept up to 50 m" in r.output and "disparities below 80.00 px dropped" in r.output
    count = int(next(line for line in Path("c.ply").read_bytes().split(b"\n") if b"element vertex" in line).split()[-1])
    assert count == int(np.isfinite(depth).sum())
    r = CliRunner().invoke(main, ["infer", "l.png", "r.png", "--random-weights", "-o", "d.png", "--fx", "8000",
                                  "--baseline", "0.5", "--depth", "far.npy", "--max-depth", "1e6"])
    assert r.exit_code == 0 and np.nanmax(np.load("far.npy")) > 50.0


def test_info_calib_reports_the_range_in_metres(tmp_path: Path) -> None:
    calib = tmp_path / "calib.txt"                                  # Middlebury: baseline in mm
    calib.write_text("cam0=[700 0 300; 0 700 200; 0 0 1]\ncam1=[700 0 300; 0 700 200; 0 0 1]\n"
                     "doffs=0\nbaseline=120\nwidth=600\nheight=400\n")
    r = CliRunner().invoke(main, ["info", "--calib", os.fspath(calib), "--json"])
    assert r.exit_code == 0, r.output
    info = json.loads(r.output)
    assert info["depth_range_m"] == pytest.approx({"near": 84 / 192, "far": 50.0})
    assert info["disparity_floor_px"] == pytest.approx(1.68) and info["focal_px"] == 700.0
    text = CliRunner().invoke(main, ["info", "--calib", os.fspath(calib)]).output
    assert "measurable depth 0.438 m" in text and "to 50 m" in text
    r = CliRunner().invoke(main, ["info", "--calib", os.fspath(calib), "--variant", "base"])
    assert r.exit_code == 2 and "on its own" in r.output


def test_v1_depth_drops_beyond_the_far_limit_and_says_so() -> None:
    pytest.importorskip("fastapi", reason="needs the serve extra")
    from fastapi.testclient import TestClient

    from helpers import files, pair
    from litematch_sdk.serve import ServeSettings, create_app

    backend = GatedBackend()
    backend.gate.set()
    app = create_app({"ones": StereoMatcher.from_backend(backend, model="ones")}, ServeSettings(),
                     {"rig": StereoRig.rectified_pair(700.0, 0.12)})
    with TestClient(app, base_url="http://127.0.0.1") as c:
        r = c.post("/v1/depth", files=files(*pair()), data={"output": "json", "local_search": "false"})
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["valid_share"] == 0.0 and r.headers["x-litematch-max-depth"] == "50"
        assert body["depth_limits"]["max_depth_from"] == "far limit"
        r = c.post("/v1/depth", files=files(*pair()), data={"output": "json", "max_depth": "100"})
        assert r.json()["valid_share"] == 1.0 and r.json()["depth_median"] == pytest.approx(84.0)
