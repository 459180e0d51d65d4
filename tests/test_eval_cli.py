from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from click.testing import CliRunner

from litematch_sdk.cli import main
from litematch_sdk.data.sample import StereoSample
from litematch_sdk.evaluation.evaluate import evaluate
from litematch_sdk.evaluation.metrics import METRIC_KEYS


def _sample(name: str, noc: bool) -> StereoSample:
    disp = np.full((4, 6), 10.0, np.float32)
    valid = np.ones((4, 6), bool)
    valid[0] = False
    img = np.zeros((4, 6, 3), np.uint8)
    return StereoSample(img, img, disp, valid, valid & (np.arange(6) >= 3) if noc else None, name)


def test_evaluate_a_function_and_a_matcher_like_object() -> None:
    samples = [_sample("a", noc=False), _sample("b", noc=True)]
    report = evaluate(lambda left, right: np.full(left.shape[:2], 11.5, np.float32), samples)
    m = report.metrics()
    assert m["epe"] == pytest.approx(1.5) and m["bad1"] == 100 and m["bad2"] == 0 and m["d1"] == 0
    assert report.regions == ("all", "noc") and report.metrics("noc")["epe"] == pytest.approx(1.5)
    assert [im.counts["all"].pixels for im in report.images] == [18, 18]
    assert report.images[1].counts["noc"].pixels == 9 and "noc" not in report.images[0].counts
    matcher = SimpleNamespace(predict=lambda left, right: SimpleNamespace(disparity=np.full((4, 6), 10.0)))
    perfect = evaluate(matcher, samples, limit=1)
    assert len(perfect.images) == 1 and perfect.metrics("all", how="pixel")["epe"] == 0
    d = perfect.to_dict()
    assert d["pairs"] == 1 and d["ms_per_pair"] > 0 and d["default_aggregate"] == "image"
    assert set(d["aggregate"]) == {"image", "pixel"} and d["images"][0]["name"] == "a"


def test_evaluate_names_the_failing_sample() -> None:
    with pytest.raises(ValueError, match="sample b: prediction"):
        evaluate(lambda left, right: np.zeros((2, 2)), [_sample("b", noc=False)])
    with pytest.raises(TypeError, match="predict\\(left, right\\) or a function"):
        evaluate(42, [_sample("b", noc=False)])


def test_eval_cli_synthetic_with_sgbm(tmp_path: Path) -> None:
    out = tmp_path / "out.json"
    res = CliRunner().invoke(main, ["eval", "--dataset", "synthetic", "--random-weights", "--pairs", "2",
                                    "--size", "64x128", "--baseline", "sgbm", "--json", str(out)])
    assert res.exit_code == 0, res.output
    assert "LiteMatch base (random weights)" in res.output and "SGBM" in res.output
    data = json.loads(out.read_text())
    assert {"command", "dataset", "pairs", "model", "weights_sha256", "results"} <= set(data)
    assert data["dataset"] == "synthetic" and data["pairs"] == 2 and data["size"] == "64x128"
    assert data["model"] == "base" and data["weights_sha256"] is None and data["random_weights"] is True
    assert data["command"].startswith("litematch eval --dataset synthetic") and "--pairs 2" in data["command"]
    assert set(data["results"]) == {"model", "sgbm"}
    for report in data["results"].values():
        assert len(report["images"]) == 2 and report["ms_per_pair"] > 0
        assert set(report["aggregate"]["image"]) == {"all", "noc"}
        assert set(report["aggregate"]["pixel"]["all"]) == set(METRIC_KEYS)
    sgbm = data["results"]["sgbm"]["aggregate"]["image"]["all"]
    assert all(math.isfinite(v) for v in sgbm.values()) and 0 <= sgbm["d1"] <= 100
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]      # atomic: no temp file left


@pytest.mark.parametrize("args, message", [
    (["--dataset", "kitti2015"], "--dataset kitti2015 needs --root PATH"),
    (["--dataset", "kitti2015", "--root", ".", "--pairs", "3"], "--size and --pairs apply only to --dataset synthetic"),
    (["--dataset", "synthetic", "--size", "64by128"], "invalid size '64by128'"),
    ([], "give --data NAME:PATH"),
    (["--data", "kitti:/tmp"], "unknown dataset 'kitti'"),
    (["--data", "folder:/nonexistent-dir"], "is not a directory"),
    (["--data", "folder:.", "--dataset", "folder"], "drop --dataset / --root"),
    (["--data", "folder:."], "no folder stereo pairs found"),
])
def test_eval_cli_argument_errors(args: list[str], message: str) -> None:
    res = CliRunner().invoke(main, ["eval", *args])
    assert res.exit_code != 0 and message in res.output


def test_eval_cli_scale_reaches_predict(tmp_path: Path) -> None:
    from litematch_sdk.data.synthetic import heldout_set
    from litematch_sdk.runtime.matcher import MatcherSpec
    from litematch_sdk.runtime.options import PredictOptions

    def run(*extra: str) -> dict:
        out = tmp_path / f"out{len(extra)}.json"
        res = CliRunner().invoke(main, ["eval", "--dataset", "synthetic", "--random-weights", "--pairs", "2",
                                        "--size", "64x128", "--backend", "torch", "--json", str(out), *extra])
        assert res.exit_code == 0, res.output
        assert ("at scale 2" in res.output) == bool(extra)
        return json.loads(out.read_text())

    scaled, plain = run("--scale", "2"), run()
    assert scaled["scale"] == 2 and plain["scale"] is None and "--scale 2" in scaled["command"]
    epe = [d["results"]["model"]["aggregate"]["image"]["all"]["epe"] for d in (scaled, plain)]
    matcher = MatcherSpec("base", backend="torch", random_init=True).build()
    direct = evaluate(lambda left, right: matcher.predict(left, right, PredictOptions(scale=2)),
                      heldout_set(2, 64, 128)).metrics()["epe"]
    assert epe[0] == pytest.approx(direct, abs=1e-4) and abs(epe[0] - epe[1]) > 1e-3
