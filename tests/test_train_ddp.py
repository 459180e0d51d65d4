"""`litematch train` as 2 DDP ranks (gloo on 127.0.0.1) against one process: same parameters, rank 0
alone writes, resume, stage-2 freezing, and a stalled rank failing the job instead of hanging it.

Each rank is a `python -m litematch_sdk.cli train` process with torchrun's environment (one test
launches through torchrun itself); ranks get their own working directory and a relative --out, so
a file written by rank 1 would land where the test can see it.
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from helpers import tiny_model
from litematch_sdk import StereoMatcher
from litematch_sdk.data.synthetic import render_pair
from litematch_sdk.training.train import TrainConfig, is_stage1_param, train
from litematch_sdk.weights import read_checkpoint, save_checkpoint

REPO = Path(__file__).resolve().parents[1]
#: flags of every run here; --lr 1e-3 so two steps move parameters well past float noise
COMMON = ["--crop", "64x96", "--batch", "2", "--lr", "1e-3", "--threads", "1", "--precision", "fp32", "--seed", "3"]
#: the same run as a TrainConfig, for the one-process reference
ONE = dict(crop=(64, 96), batch=2, lr=1e-3, threads=1, precision="fp32", seed=3, val_pairs=1)
WAIT_S = 300                     # a launch takes seconds; this only bounds a hang


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rank_env(home: Path, **extra: str) -> dict[str, str]:
    """The environment of a rank: loopback only, one thread, an empty manifest and cache."""
    return {**os.environ, "MASTER_ADDR": "127.0.0.1", "GLOO_SOCKET_IFNAME": "lo", "OMP_NUM_THREADS": "1",
            "PYTHONPATH": str(REPO), "LITEMATCH_HOME": str(home / "home"),
            "LITEMATCH_MANIFEST_DIR": str(home / "manifest"), **extra}


def launch(args: list[str], cwds: list[Path], home: Path, timeout_s: float = WAIT_S) -> list[subprocess.Popen]:
    """One niced process per rank, rank r in cwds[r], with the variables torchrun gives its workers."""
    port, world = str(free_port()), str(len(cwds))
    procs = []
    for rank, cwd in enumerate(cwds):
        cwd.mkdir(parents=True, exist_ok=True)
        env = rank_env(home, RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=world, LOCAL_WORLD_SIZE=world,
                       MASTER_PORT=port)
        procs.append(subprocess.Popen([sys.executable, "-m", "litematch_sdk.cli", "train", *args], cwd=cwd, env=env,
                                      stdout=subprocess.PIPE, stderr=open(cwd / "stderr.txt", "w"), text=True,
                                      preexec_fn=lambda: os.nice(10)))
    return procs


def finish(procs: list[subprocess.Popen], cwds: list[Path]) -> list[str]:
    """Wait for every rank; their stdout + stderr, after asserting each exited 0."""
    logs = []
    for p, cwd in zip(procs, cwds):
        out, _ = p.communicate(timeout=WAIT_S)
        logs.append(out + (cwd / "stderr.txt").read_text())
        assert p.returncode == 0, logs[-1]
    return logs


def weights(trainer_state: Path) -> dict[str, torch.Tensor]:
    return torch.load(trainer_state, weights_only=True)["model"]


def assert_same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor], start: dict[str, torch.Tensor]) -> None:
    """a == b to float tolerance, and training moved them well past it (normalising each rank's
    loss by its own pixel count, DDP's usual practice, instead of the global count: 3e-4 apart)."""
    assert a.keys() == b.keys()
    diff = max((a[k] - b[k]).abs().max().item() for k in a)
    moved = max((a[k] - start[k]).abs().max().item() for k in a if a[k].is_floating_point())
    assert diff < 1e-6 and moved > 1e-4, (diff, moved)


@pytest.fixture(scope="module")
def home(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("ddp")
    (root / "manifest").mkdir()
    for variant in ("base", "ir"):
        save_checkpoint(root / f"init-{variant}.pt", tiny_model(variant), half=False)
    return root


@pytest.fixture(scope="module")
def stage1(home: Path) -> dict:
    """2 ranks x 1 pair, stage 1, 2 steps; beside it the same run in this process."""
    cwds = [home / "rank0", home / "rank1"]
    procs = launch(["--stage", "1", "--steps", "2", "--val-every", "1", "--init", str(home / "init-base.pt"),
                    "--out", "runs/s1", *COMMON], cwds, home)
    one = train(TrainConfig(stage=1, steps=2, init=str(home / "init-base.pt"), out=str(home / "one"), **ONE),
                log=lambda s: None)
    return {"logs": finish(procs, cwds), "cwds": cwds, "one": one.parent, "out": cwds[0] / "runs" / "s1"}


def test_two_ranks_train_what_one_process_trains_and_rank0_alone_writes(home: Path, stage1: dict):
    out, (log0, log1) = stage1["out"], stage1["logs"]
    start = torch.load(home / "init-base.pt", weights_only=True)["state_dict"]
    assert_same(weights(out / "trainer_state.pt"), weights(stage1["one"] / "trainer_state.pt"), start)
    assert "2 ranks x 1 pairs of the global batch 2" in log0 and log0.count("val step") == 2
    assert sorted(p.name for p in stage1["cwds"][1].iterdir()) == ["stderr.txt"]       # rank 1 wrote nothing
    assert "val step" not in log1 and "wrote" not in log1
    ckpt = read_checkpoint(out / "last.pt")
    assert ckpt.meta["steps"] == 2 and not any(k.startswith("module.") for k in ckpt.state_dict)
    assert ckpt.meta["provenance"]["command"].startswith("torchrun --nnodes 1 --nproc-per-node 2 -m litematch_sdk.cli "
                                                         "train --stage 1")
    pair = render_pair(5, 64, 96)
    result = StereoMatcher(str(out / "last.pt"), backend="torch").predict(pair.left, pair.right)
    assert np.isfinite(result.disparity).all()


def test_resume_on_two_ranks_continues_at_the_saved_step(home: Path, stage1: dict):
    state = stage1["out"] / "trainer_state.pt"
    with pytest.raises(ValueError, match=r"saved by a run on 2 rank\(s\), this one has 1: resume on 2"):
        train(TrainConfig(stage=1, steps=3, resume=str(state), out=str(home / "refused"), **ONE), log=lambda s: None)
    cwds = [home / "resume0", home / "resume1"]
    procs = launch(["--stage", "1", "--steps", "3", "--val-every", "1", "--init", str(home / "init-base.pt"),
                    "--resume", str(state), "--out", "runs/s1", *COMMON], cwds, home)
    one = stage1["one"]
    train(TrainConfig(stage=1, steps=3, init=str(home / "init-base.pt"), resume=str(one / "trainer_state.pt"),
                      out=str(one), **ONE), log=lambda s: None)
    log0, _ = finish(procs, cwds)
    assert "resumed at step 2" in log0 and log0.count("val step") == 1                 # only step 3 is new
    out = cwds[0] / "runs" / "s1"
    assert read_checkpoint(out / "last.pt").meta["steps"] == 3
    assert_same(weights(out / "trainer_state.pt"), weights(one / "trainer_state.pt"), weights(state))


def test_stage2_under_torchrun_keeps_stage1_frozen_and_matches_one_process(home: Path):
    init = home / "init-ir.pt"
    cwd = home / "torchrun"
    cwd.mkdir()
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nnodes", "1", "--nproc-per-node", "2",
           "--master-addr", "127.0.0.1", "--master-port", str(free_port()), "-m", "litematch_sdk.cli", "train",
           "--stage", "2", "--variant", "ir", "--iters", "2", "--steps", "2", "--val-every", "2", "--init", str(init),
           "--out", "runs/ir", *COMMON]
    proc = subprocess.Popen(cmd, cwd=cwd, env=rank_env(home), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, preexec_fn=lambda: os.nice(10))
    one = train(TrainConfig(stage=2, variant="ir", iters=2, steps=2, init=str(init), out=str(home / "one_ir"), **ONE),
                log=lambda s: None)
    log = proc.communicate(timeout=WAIT_S)[0]
    assert proc.returncode == 0, log
    start = torch.load(init, weights_only=True)["state_dict"]
    after = weights(cwd / "runs" / "ir" / "trainer_state.pt")
    assert "2 ranks x 1 pairs" in log
    assert all(torch.equal(after[k], start[k]) for k in start if is_stage1_param(k))
    assert {k.split(".")[0] for k in start if not torch.equal(after[k], start[k])} >= {"ir", "refine"}
    assert_same(after, weights(one.parent / "trainer_state.pt"), start)


def test_a_stalled_rank_fails_the_job_with_a_clear_message(home: Path):
    cwds = [home / "stall0", home / "stall1"]
    procs = launch(["--stage", "1", "--steps", "100000", "--val-every", "100000", "--ddp-timeout", "5",
                    "--init", str(home / "init-base.pt"), "--out", "runs/s1", *COMMON], cwds, home)
    try:
        deadline = time.monotonic() + WAIT_S
        while "precision" not in (cwds[0] / "stderr.txt").read_text():     # both ranks are in the DDP loop
            assert procs[0].poll() is None and time.monotonic() < deadline, (cwds[0] / "stderr.txt").read_text()
            time.sleep(0.2)
        procs[1].send_signal(signal.SIGSTOP)                                 # rank 1 hangs, its sockets stay open
        stopped = time.monotonic()
        procs[0].communicate(timeout=WAIT_S)
        waited = time.monotonic() - stopped
    finally:
        procs[1].kill()
        procs[1].communicate()
    err = (cwds[0] / "stderr.txt").read_text()
    assert procs[0].returncode == 1, err
    assert "Error: rank 0 of 2 stopped:" in err and "another rank died, or stalled longer than --ddp-timeout" in err
    assert "Traceback" not in err and waited < 120, waited


def test_the_global_batch_splits_evenly_and_torchrun_variables_are_checked():
    from litematch_sdk.training.train_ddp import Job, Ranks, rank_device, ranks_from_env

    assert [Job(Ranks(r, 2), "cpu").share(4) for r in (0, 1)] == [range(0, 2), range(2, 4)]
    assert Job(Ranks(), "cpu").share(3) == range(3)
    with pytest.raises(ValueError, match="--batch 3 is the global batch and must split evenly over 2 ranks; "
                                         "use a multiple of 2 such as --batch 4"):
        Job(Ranks(0, 2), "cpu").share(3)
    with pytest.raises(ValueError, match="such as --batch 4"):
        Job(Ranks(0, 4), "cpu").share(1)
    assert ranks_from_env({}) == Ranks() and ranks_from_env({"WORLD_SIZE": "1"}) == Ranks()
    env = {"WORLD_SIZE": "4", "RANK": "3", "LOCAL_RANK": "1", "LOCAL_WORLD_SIZE": "2"}
    assert ranks_from_env(env) == Ranks(3, 4, 1, 2)
    with pytest.raises(ValueError, match="launch with torchrun"):
        ranks_from_env({"WORLD_SIZE": "2"})
    with pytest.raises(ValueError, match="pass --device cuda, not cuda:1"):
        rank_device("cuda:1", Ranks(0, 2))
    assert rank_device("cpu", Ranks(1, 2)) == "cpu"
