"""Batch inference on a local Ray cluster (2 CPUs): parity with `predict`, a bad pair, resume, a killed worker.

One Ray session and one tiny-image run are shared by the module (Ray takes seconds to start);
every job writes a checkpoint-loaded model's outputs (trained-shape random weights saved once,
so all actors hold the same weights) and is compared with single-process predictions.
"""
from __future__ import annotations

import csv
import json
import os
import pickle
import shutil
import signal
import sys
from collections.abc import Iterator
from importlib.util import find_spec
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from litematch_sdk import StereoMatcher
from litematch_sdk.camera import StereoRig
from litematch_sdk.cli import main
from litematch_sdk.io import read_disparity
from litematch_sdk.io.pairing import Pair
from litematch_sdk.model import build_model
from litematch_sdk.ray_inference import (
    BatchSpec,
    DistributedError,
    MatcherSpec,
    RayMissingError,
    import_ray,
    infer_pairs,
    plan_pairs,
)
from litematch_sdk.runtime.options import PredictOptions
from litematch_sdk.weights import save_checkpoint, sha256_file

needs_ray = pytest.mark.skipif(find_spec("ray") is None,
                               reason="ray is not installed: pip install 'litematch-sdk[ray]' (or '.[test]')")
NAMES = ("a", "b", "c", "d")


def write_pair(left: Path, right: Path, seed: int, h: int = 64, w: int = 96) -> None:
    img = np.random.default_rng(seed).integers(0, 255, (h, w, 3), dtype=np.uint8)
    for path, im in ((left, img), (right, np.roll(img, -3, axis=1))):
        path.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(path), im)


def lines(path: Path) -> list[dict]:
    """The readable lines of a results file (a torn line, as a killed driver leaves, is not one)."""
    out = []
    for s in path.read_text().splitlines():
        try:
            out.append(json.loads(s))
        except json.JSONDecodeError:
            pass
    return out


@pytest.fixture(scope="module")
def ray_session() -> Iterator[None]:
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"OMP_NUM_THREADS": "1"}})
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """A saved base model, four 96x64 pairs and their single-process (1 thread) predictions."""
    root = tmp_path_factory.mktemp("dist")
    ckpt = save_checkpoint(root / "model.pt", build_model("base"))
    for i, n in enumerate(NAMES):
        write_pair(root / "L" / f"{n}.png", root / "R" / f"{n}.png", seed=i)
    matcher = StereoMatcher(ckpt, backend="torch", threads=1)
    ref = {n: matcher.predict(root / "L" / f"{n}.png", root / "R" / f"{n}.png") for n in NAMES}
    return {"root": root, "ckpt": ckpt, "ref": ref, "pairs": [Pair.of(root / "L" / f"{n}.png", root / "R" / f"{n}.png")
                                                            for n in NAMES]}


def spec(data: dict) -> MatcherSpec:
    return MatcherSpec(str(data["ckpt"]), backend="torch")


def assert_outputs_match(out: Path, data: dict, names: tuple[str, ...] = NAMES) -> None:
    for n in names:
        want = data["ref"][n]
        disp, valid = read_disparity(out / f"{n}_disp.npy")
        np.testing.assert_array_equal(np.where(want.valid, want.disparity, 0), disp)
        np.testing.assert_array_equal(want.valid, valid)
        np.testing.assert_array_equal(cv2.imread(str(out / f"{n}_conf.png"), cv2.IMREAD_UNCHANGED),
                                      want.confidence_image())
        np.testing.assert_array_equal(cv2.imread(str(out / f"{n}.png"))[:, :, ::-1], want.colorize())


@pytest.fixture(scope="module")
def first_run(ray_session: None, data: dict) -> tuple[Path, object]:
    out = data["root"] / "out"
    summary = infer_pairs((data["root"] / "L", data["root"] / "R"), BatchSpec(out, raw=".npy", confidence=".png"),
                          spec(data), workers=2)
    return out, summary


def test_missing_ray_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(RayMissingError, match=r"pip install 'litematch-sdk\[ray\]'"):
        import_ray()


def test_cli_refuses_random_weights_and_single_pairs_on_ray(tmp_path: Path) -> None:
    """Refused before Ray starts: random weights would differ per actor; --ray runs batches."""
    write_pair(tmp_path / "L" / "a.png", tmp_path / "R" / "a.png", seed=0)
    run = lambda *a: CliRunner().invoke(main, ["infer", *a, "-o", str(tmp_path / "out"), "--ray", "local"])
    res = run("--left-dir", str(tmp_path / "L"), "--right-dir", str(tmp_path / "R"), "--random-weights")
    assert res.exit_code == 1 and "--random-weights cannot run on Ray" in res.stderr, res.output
    res = run(str(tmp_path / "L" / "a.png"), str(tmp_path / "R" / "a.png"))
    assert res.exit_code == 2 and "--ray runs batches" in res.output
    assert not (tmp_path / "out").exists()


@needs_ray
def test_two_workers_write_what_predict_gives(first_run: tuple, data: dict) -> None:
    out, summary = first_run
    assert (summary.ok, summary.failed, summary.skipped, summary.exit_code) == (4, 0, 0, 0)
    assert_outputs_match(out, data)
    records = lines(out / "results.jsonl")
    assert sorted(r["name"] for r in records) == list(NAMES)
    sha = sha256_file(data["ckpt"])
    for r in records:
        assert r["status"] == "ok" and r["error"] is None and r["backend"] == "torch" and r["weights_sha256"] == sha
        assert r["latency_ms"] >= r["model_ms"] > 0
        assert sorted(Path(p).name for p in r["outputs"]) == sorted([f"{r['name']}{s}" for s in
                                                                     (".png", "_disp.npy", "_conf.png")])


@needs_ray
def test_rerun_does_only_the_missing_pairs(first_run: tuple, data: dict, tmp_path: Path,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """What an interrupted job leaves: whole pairs, a pair with one file of three, a stale temp file,
    a torn last results line. The rerun redoes the two incomplete pairs and touches nothing else."""
    out = tmp_path / "out"
    shutil.copytree(first_run[0], out)
    (out / "c.png").unlink()
    for f in out.glob("d*"):
        f.unlink()
    (out / ".d.1234abcd.tmp.png").write_bytes(b"\x89PNG half")
    results = out / "results.jsonl"
    kept = [r for r in lines(results) if r["name"] not in ("c", "d")]
    results.write_text("".join(json.dumps(r) + "\n" for r in kept) + '{"name": "d", "sta')
    before = {p.name: p.stat().st_mtime_ns for p in out.glob("[ab]*")}
    batch = BatchSpec(out, raw=".npy", confidence=".png")
    assert [p.name for p in plan_pairs(data["pairs"], batch)[0]] == ["c", "d"]

    summary = infer_pairs(data["pairs"], batch, spec(data), workers=2)
    assert (summary.ok, summary.failed, summary.skipped) == (2, 0, 2)
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("[ab]*")} == before
    assert_outputs_match(out, data)
    new = lines(results)[len(kept):]
    assert sorted(r["name"] for r in new) == ["c", "d"] and {r["status"] for r in new} == {"ok"}

    monkeypatch.setattr("litematch_sdk.ray_inference.job.import_ray", lambda: pytest.fail("Ray started for no work"))
    again = infer_pairs(data["pairs"], batch, spec(data), workers=2)
    assert (again.ok, again.skipped, len(lines(results))) == (0, 4, len(kept) + 2)


@needs_ray
def test_cli_reports_a_corrupt_pair_finishes_the_rest_and_exits_1(ray_session: None, data: dict,
                                                                   tmp_path: Path) -> None:
    (tmp_path / "bad.png").write_bytes(b"not a png")
    rows = [{"left": str(data["root"] / "L" / "a.png"), "right": str(data["root"] / "R" / "a.png"), "name": "a"},
            {"left": str(data["root"] / "L" / "b.png"), "right": "bad.png", "name": "broken"},
            {"left": str(data["root"] / "L" / "c.png"), "right": str(data["root"] / "R" / "c.png"), "name": "c"}]
    with (tmp_path / "pairs.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["left", "right", "name"])
        writer.writeheader()
        writer.writerows(rows)
    res = CliRunner().invoke(main, ["infer", "--manifest", str(tmp_path / "pairs.csv"), "-o", str(tmp_path / "out"),
                                    "--raw", ".npy", "--confidence", ".png", "--backend", "torch",
                                    "--model", str(data["ckpt"]), "--ray", "local", "--workers", "2"])
    assert res.exit_code == 1, res.output
    assert "bad.png" in res.stderr and "corrupt" in res.stderr and "1 of 3 pairs failed" in res.stderr
    assert "2 done, 1 failed, 0 already complete, of 3 pairs" in res.stdout
    assert not list((tmp_path / "out").glob("broken*"))
    assert_outputs_match(tmp_path / "out", data, ("a", "c"))
    status = {r["name"]: (r["status"], r["error"]) for r in lines(tmp_path / "out" / "results.jsonl")}
    assert status["a"] == status["c"] == ("ok", None)
    assert status["broken"][0] == "failed" and "ImageError" in status["broken"][1]


@needs_ray
def test_a_model_no_worker_can_load_stops_the_job_with_its_error(ray_session: None, data: dict,
                                                                  tmp_path: Path) -> None:
    with pytest.raises(DistributedError, match=r"the Ray job stopped after 0 of 4 pairs: .*nope\.pt.*rerun to resume"):
        infer_pairs(data["pairs"], BatchSpec(tmp_path / "out"), MatcherSpec(str(tmp_path / "nope.pt"), backend="torch"))
    assert not list((tmp_path / "out").glob("*.png"))


@needs_ray
def test_a_killed_worker_is_restarted_and_every_output_written_once(ray_session: None, data: dict,
                                                                    tmp_path: Path) -> None:
    """One actor, SIGKILLed after its first pair: the job can only finish through Ray's restart and retries."""
    killed: list[int] = []

    def kill_first_worker(record: dict) -> None:
        if not killed:
            killed.append(int(record["worker"].rsplit(":", 1)[1]))
            os.kill(killed[0], signal.SIGKILL)

    out = tmp_path / "out"
    summary = infer_pairs(data["pairs"], BatchSpec(out, raw=".npy", confidence=".png"), spec(data), workers=1,
                          max_task_retries=2, on_result=kill_first_worker)
    assert (summary.ok, summary.failed) == (4, 0)
    records = lines(out / "results.jsonl")
    assert sorted(r["name"] for r in records) == list(NAMES)
    pids = [int(r["worker"].rsplit(":", 1)[1]) for r in records]
    assert pids[0] == killed[0] and len(set(pids)) == 2          # the later pairs ran on the restarted actor
    assert_outputs_match(out, data)
    # a write cut by the kill leaves a hidden temp
    visible = [p.name for p in out.iterdir() if not p.name.startswith(".")]
    assert sorted(visible) == sorted(["results.jsonl"] + [
        f"{n}{s}" for n in NAMES for s in (".png", "_disp.npy", "_conf.png")])


#: A rectified Middlebury-style rig for the 96x64 pairs, in millimetres with doffs 2 px.
CALIB_TXT = ("cam0=[80 0 47.5; 0 80 31.5; 0 0 1]\ncam1=[80 0 49.5; 0 80 31.5; 0 0 1]\ndoffs=2\nbaseline=250\n"
             "width=96\nheight=64\nndisp=64\n")


def test_a_batch_spec_with_a_rig_pickles_small_and_depth_needs_the_rig(tmp_path: Path) -> None:
    """What travels to every actor: the rig without its lock and cached maps (kilobytes, not the maps' megabytes)."""
    (tmp_path / "calib.txt").write_text(CALIB_TXT)
    rig = StereoRig.from_file(tmp_path / "calib.txt")
    rig.rectification((96, 64))
    spec_ = BatchSpec(tmp_path / "out", depth=".npy", ply=True, options=PredictOptions(rig=rig, lr_check=1.0))
    blob = pickle.dumps(spec_)
    assert len(blob) < 4096
    back = pickle.loads(blob)
    back_rig = back.options.rig
    assert back_rig is not rig and back_rig.rectification((96, 64)).doffs == 2.0 and back_rig.unit == "mm"
    targets = back.targets("a")
    assert back.options.lr_check == 1.0 and (targets.depth, targets.ply) == (tmp_path / "out" / "a_depth.npy",
                                                                                  tmp_path / "out" / "a.ply")
    with pytest.raises(ValueError, match=r"depth and ply outputs need the calibration: "
                                         r"pass BatchSpec\(options=PredictOptions\(rig="):
        infer_pairs([(tmp_path / "l.png", tmp_path / "r.png")], BatchSpec(tmp_path / "out", depth=".npy"))


@needs_ray
def test_ray_writes_the_bytes_of_single_process_infer_with_a_rig_colorbar_and_precision(
        ray_session: None, data: dict, tmp_path: Path, isolated_home: Path) -> None:
    """Depth in mm-rig units, a PLY, a metre-labelled bar with a fixed range, the lr-check filter and bf16:
    every file the Ray workers write equals, byte for byte, what `litematch infer` writes on this machine."""
    (tmp_path / "calib.txt").write_text(CALIB_TXT)
    args = ["infer", "--left-dir", str(data["root"] / "L"), "--right-dir", str(data["root"] / "R"), "--raw", ".npy",
            "--confidence", ".png", "--calib", str(tmp_path / "calib.txt"), "--depth", ".npy", "--ply", "ply",
            "--lr-check", "--max-depth", "20000", "--colorbar", "--vmin", "2", "--vmax", "30", "--cmap", "magma",
            "--precision", "bf16", "--backend", "torch", "--model", str(data["ckpt"])]
    res = CliRunner().invoke(main, [*args, "-o", str(tmp_path / "single")])
    assert res.exit_code == 0, res.output
    res = CliRunner().invoke(main, [*args, "-o", str(tmp_path / "ray"), "--ray", "local", "--workers", "2"])
    assert res.exit_code == 0, res.output
    assert "4 done, 0 failed" in res.stdout
    single = sorted(p.name for p in (tmp_path / "single").iterdir())
    assert single == sorted(f"{n}{s}" for n in NAMES for s in (".png", "_disp.npy", "_conf.png", "_depth.npy", ".ply"))
    assert sorted(p.name for p in (tmp_path / "ray").iterdir()) == sorted(single + ["results.jsonl"])
    for name in single:
        assert (tmp_path / "ray" / name).read_bytes() == (tmp_path / "single" / name).read_bytes(), name
    bf16 = [read_disparity(tmp_path / "ray" / f"{n}_disp.npy")[0] for n in NAMES]       # not the f32 predictions
    assert not all(np.array_equal(d, np.where(data["ref"][n].valid, data["ref"][n].disparity, 0))
                   for d, n in zip(bf16, NAMES))


def test_a_rerun_with_other_options_redoes_the_pairs(data: dict, tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """A rerun with --cmap bone said "4 already complete" and kept the turbo pictures; now only a
    rerun with the same options resumes, and another redoes (overwrites) every pair. Ray's part is
    faked: what is planned is what this checks."""
    from litematch_sdk.runtime.viz import Style

    ran: list[list[str]] = []

    def fake_run(todo, batch, matcher, log, summary, on_result, **kw) -> None:
        ran.append([p.name for p in todo])
        for p in todo:
            for path in batch.targets(p.name).paths():
                path.write_bytes(b"x")
            log.append({"name": p.name, "left": str(p.left), "right": str(p.right), "status": "ok",
                        "options": kw.get("options")})
            summary.ok += 1

    monkeypatch.setattr("litematch_sdk.ray_inference.job._run", fake_run)
    out = tmp_path / "out"
    turbo = BatchSpec(out, raw=".npy")
    bone = BatchSpec(out, raw=".npy", options=PredictOptions(style=Style(cmap="bone")))
    assert infer_pairs(data["pairs"], turbo, spec(data)).ok == 4
    assert infer_pairs(data["pairs"], turbo, spec(data)).skipped == 4                  # same options: resumes
    again = infer_pairs(data["pairs"], bone, spec(data))
    assert (again.ok, again.skipped) == (4, 0)
    other_model = infer_pairs(data["pairs"], bone, MatcherSpec(str(data["ckpt"]), backend="torch", iters=3))
    assert (other_model.ok, other_model.skipped) == (4, 0)
    assert ran == [list(NAMES)] * 3


# --------------------------------------------------------------------------- a local instance stays on loopback

LISTENERS = r"""
import glob, os, socket, struct, sys, warnings
warnings.simplefilter("error")                              # a RayExposedWarning fails the run
from litematch_sdk.ray_inference.job import RAY_LOOPBACK_ENV, _connect, _loopback_ray
from litematch_sdk.ray_inference import import_ray

with _loopback_ray("local"):
    ray = import_ray()
    started = _connect(ray, "local")
assert started and RAY_LOOPBACK_ENV not in os.environ       # restored for what this process starts later

@ray.remote
def pid():
    return os.getpid()
ray.get(pid.remote())                                        # a worker is running too

def tree(p):
    out = {p}
    for f in glob.glob(f"/proc/{p}/task/*/children"):
        for c in open(f).read().split():
            out |= tree(int(c))
    return out
sockets = {}
for p in tree(os.getpid()):
    for fd in glob.glob(f"/proc/{p}/fd/*"):
        try:
            link = os.readlink(fd)
        except OSError:
            continue
        if link.startswith("socket:["):
            sockets[link[8:-1]] = open(f"/proc/{p}/comm").read().strip()
def ip(hexip):
    b = bytes.fromhex(hexip)
    words = b"".join(struct.pack("<I", struct.unpack(">I", b[i:i + 4])[0]) for i in range(0, len(b), 4))
    return socket.inet_ntop(socket.AF_INET if len(b) == 4 else socket.AF_INET6, words)
for table in ("/proc/net/tcp", "/proc/net/tcp6"):
    for row in open(table).read().splitlines()[1:]:
        f = row.split()
        if f[3] == "0A" and f[9] in sockets:                # LISTEN, one of the instance's processes
            print(sockets[f[9]], ip(f[1].split(":")[0]))
ray.shutdown()
"""


@needs_ray
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_local_instance_listens_on_loopback_only(tmp_path: Path) -> None:
    """Every listening socket of the instance `--ray local` starts (GCS, raylet,
    agents, a worker) is on 127.0.0.1 (or ::ffff:127.0.0.1); before, on the machine's address and ::."""
    import ipaddress
    import subprocess

    env = {k: v for k, v in os.environ.items() if k != "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"}
    out = subprocess.run([sys.executable, "-c", LISTENERS], capture_output=True, text=True, timeout=120,
                         env={**env, "OMP_NUM_THREADS": "1"}, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    listeners = [line.split() for line in out.stdout.splitlines()]
    assert {"gcs_server", "raylet"} <= {name for name, _ in listeners}, out.stdout
    def loopback(ip: str) -> bool:
        a = ipaddress.ip_address(ip)
        return a.is_loopback or bool(getattr(a, "ipv4_mapped", None) and a.ipv4_mapped.is_loopback)
    exposed = [(name, ip) for name, ip in listeners if not loopback(ip)]
    assert exposed == [], exposed


def test_a_local_instance_off_loopback_warns(monkeypatch: pytest.MonkeyPatch) -> None:
    from types import SimpleNamespace

    from litematch_sdk.ray_inference.job import RAY_LOOPBACK_ENV, RayExposedWarning, _connect, _loopback_ray

    def fake(ip: str) -> SimpleNamespace:
        return SimpleNamespace(is_initialized=lambda: False, init=lambda address: None,
                               util=SimpleNamespace(get_node_ip_address=lambda: ip))
    with pytest.warns(RayExposedWarning, match="listens on 192.0.2.2 .*set RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 before"):
        assert _connect(fake("192.0.2.2"), "local")
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert _connect(fake("127.0.0.1"), None) and _connect(fake("192.0.2.2"), "auto")   # a cluster's own address
    monkeypatch.delenv(RAY_LOOPBACK_ENV, raising=False)
    monkeypatch.delitem(sys.modules, "ray", raising=False)
    with _loopback_ray("local"):
        assert os.environ[RAY_LOOPBACK_ENV] == "0"
    assert RAY_LOOPBACK_ENV not in os.environ
    with _loopback_ray("auto"):
        assert RAY_LOOPBACK_ENV not in os.environ
    monkeypatch.setitem(sys.modules, "ray", SimpleNamespace())          # imported already: too late, left alone
    with _loopback_ray("local"):
        assert RAY_LOOPBACK_ENV not in os.environ
