"""Data-parallel training under torchrun: one process per device, gradients averaged by PyTorch DDP.

`litematch train` reads torchrun's environment (RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR/PORT);
without it the job is one process and every `Job` method is the identity. Under N ranks
(docs/training.md):

* ``--batch`` is the global batch: rank r renders its N-th of the pairs a one-process run renders
  at that step (`Job.share`), and each loss term divides by the all-ranks count of what it
  averages (`Job.count`), so the averaged gradients are those of the global-batch mean and
  N ranks train what one process would with the same flags (to float tolerance);
* ``--lr`` is the peak LR of that global batch; nothing is rescaled with N;
* rank 0 alone validates, logs and writes; checkpoints hold the unwrapped model (no ``module.``).

gloo on CPU, nccl on CUDA (rank r on cuda:LOCAL_RANK). Every collective has a timeout
(``--ddp-timeout``; joining at the start waits at least `JOIN_TIMEOUT_S`), so a rank that dies
or stalls fails the job with `RankFailure` instead of hanging it.
"""
from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass
from datetime import timedelta
from typing import Any, Iterator, Mapping

import torch
import torch.distributed as dist

from .losses import own_count

#: Default seconds a rank waits for the others in one collective (torch's own default, 30 min):
#: long enough for rank 0's validation and checkpoint while the others wait.
DEFAULT_TIMEOUT_S = 1800.0
#: Least seconds a rank waits at the start for the others to join (a rank's start can lag by its
#: imports or a slow disk; that is no stall).
JOIN_TIMEOUT_S = 600.0
#: Marks of an error raised by a collective (gloo, nccl, the rendezvous store) rather than by this rank.
_COLLECTIVE_MARKS = ("gloo", "nccl", "timed out", "timeout", "connection", "peer", "store")


class RankFailure(RuntimeError):
    """A rank of a data-parallel job stopped: its own error or a collective that failed or timed out."""


@dataclass(frozen=True)
class Ranks:
    """This process's place in the job: `rank` of `world`; `local_rank` of `local_world` on its node."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0
    local_world: int = 1


def ranks_from_env(env: Mapping[str, str] = os.environ) -> Ranks:
    """torchrun's RANK / WORLD_SIZE / LOCAL_RANK / LOCAL_WORLD_SIZE; one process where WORLD_SIZE <= 1."""
    try:
        world = int(env.get("WORLD_SIZE", "1"))
        if world <= 1:
            return Ranks()
        rank, local = int(env["RANK"]), int(env.get("LOCAL_RANK", env["RANK"]))
        local_world = int(env.get("LOCAL_WORLD_SIZE", world))
    except (KeyError, ValueError) as e:
        raise ValueError(f"WORLD_SIZE is set but RANK/LOCAL_RANK are missing or not integers ({e}); "
                         "launch with torchrun, which sets them all") from None
    if not 0 <= rank < world:
        raise ValueError(f"RANK {rank} is outside WORLD_SIZE {world}")
    return Ranks(rank, world, local, local_world)


def rank_device(device: str, ranks: Ranks) -> str:
    """The device of this rank: ``cuda`` -> ``cuda:LOCAL_RANK`` under torchrun; anything else as given."""
    if ranks.world == 1 or not device.startswith("cuda"):
        return device
    if device != "cuda":
        raise ValueError(f"under torchrun every rank trains on cuda:LOCAL_RANK; pass --device cuda, not {device}")
    if ranks.local_rank >= torch.cuda.device_count():
        raise ValueError(f"LOCAL_RANK {ranks.local_rank} but torch sees {torch.cuda.device_count()} CUDA devices; "
                         "use --nproc-per-node no larger than the GPUs of a node")
    return f"cuda:{ranks.local_rank}"


def _collective(e: BaseException) -> bool:
    return isinstance(e, dist.DistError) or any(m in str(e).lower() for m in _COLLECTIVE_MARKS)


class Job:
    """This process's part in training: one process (every method the identity) or one DDP rank."""

    def __init__(self, ranks: Ranks, device: str, group: dist.ProcessGroup | None = None) -> None:
        self.ranks, self.device, self.group = ranks, device, group

    @property
    def main(self) -> bool:
        """Whether this process validates, logs and writes (rank 0)."""
        return self.ranks.rank == 0

    @property
    def world(self) -> int:
        return self.ranks.world

    def share(self, batch: int) -> range:
        """The positions of a global batch of `batch` pairs that this rank renders."""
        n, rest = divmod(batch, self.world)
        if rest or not n:
            fit = self.world * max(1, round(batch / self.world))
            raise ValueError(f"--batch {batch} is the global batch and must split evenly over {self.world} ranks; "
                             f"use a multiple of {self.world} such as --batch {fit}")
        return range(self.ranks.rank * n, (self.ranks.rank + 1) * n)

    def wrap(self, model: torch.nn.Module) -> torch.nn.Module:
        """The module to run forward/backward through (DDP averages its gradients over ranks)."""
        if self.world == 1:
            return model
        ids = [torch.device(self.device).index] if self.device.startswith("cuda") else None
        return torch.nn.parallel.DistributedDataParallel(model, device_ids=ids, process_group=self.group)

    def count(self, n: torch.Tensor) -> torch.Tensor:
        """What a loss term averaging `n` local elements divides by (`losses.Denominator`).

        One process: n (at least 1). N ranks: the all-ranks count / N, so DDP's mean over ranks
        of the gradients is the gradient of the mean over the global batch.
        """
        if self.world == 1:
            return own_count(n)
        total = n.detach().float().clone()
        dist.all_reduce(total, group=self.group)
        return total.clamp_min(1) / self.world

    def mean(self, x: torch.Tensor) -> float:
        """The mean over ranks of a scalar (each rank's loss share -> the global-batch loss)."""
        if self.world == 1:
            return x.item()
        x = x.detach().float().clone()
        dist.all_reduce(x, group=self.group)
        return x.item() / self.world

    def agree(self, x: float) -> float:
        """Rank 0's value of `x` on every rank (its clock drives a --minutes schedule and the stop)."""
        if self.world == 1:
            return x
        t = torch.tensor([x], dtype=torch.float64, device=self.device)
        dist.broadcast(t, 0, group=self.group)
        return t.item()

    def provenance(self, prov: dict[str, Any]) -> dict[str, Any]:
        """The provenance record with the torchrun launch and the rank count."""
        if self.world == 1:
            return prov
        nodes = self.world // self.ranks.local_world
        cmd = prov["command"].removeprefix("litematch ")
        return {**prov, "hardware": f"{self.world} ranks x {prov['hardware']}",
                "command": f"torchrun --nnodes {nodes} --nproc-per-node {self.ranks.local_world} "
                           f"-m litematch_sdk.cli {cmd}"}

    def fail(self, e: BaseException) -> RankFailure:
        """`e` as a RankFailure that names this rank and, for a collective, the likely cause."""
        head = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        msg = f"rank {self.ranks.rank} of {self.world} stopped: {head}"
        if _collective(e):
            msg += (" -- a collective with the other ranks failed: another rank died, or stalled longer than "
                    "--ddp-timeout; see its log (torchrun names the first rank that failed)")
        return RankFailure(msg)


@contextlib.contextmanager
def joined(device: str, timeout_s: float = DEFAULT_TIMEOUT_S,
           env: Mapping[str, str] = os.environ) -> Iterator[Job]:
    """The Job of this process: under torchrun, join the process group (gloo on CPU, nccl on
    CUDA) for the block, wait for rank 0 at its end and leave; errors come out as `RankFailure`.

    Collectives run on a group whose timeout is `timeout_s`; joining waits at least `JOIN_TIMEOUT_S`."""
    ranks = ranks_from_env(env)
    device = rank_device(device, ranks)
    if ranks.world == 1:
        yield Job(ranks, device)
        return
    if device.startswith("cuda"):
        torch.cuda.set_device(device)
    join_s = max(timeout_s, JOIN_TIMEOUT_S)
    try:
        dist.init_process_group("nccl" if device.startswith("cuda") else "gloo", timeout=timedelta(seconds=join_s))
        job = Job(ranks, device, dist.new_group(timeout=timedelta(seconds=timeout_s)))
    except (RuntimeError, ValueError) as e:
        where = f"{env.get('MASTER_ADDR', '?')}:{env.get('MASTER_PORT', '?')}"
        raise RankFailure(f"rank {ranks.rank} of {ranks.world} could not join the others at {where} within "
                          f"{join_s:g} s: {e}") from e
    try:
        yield job
        dist.barrier(group=job.group)         # the others wait for rank 0's last validation and checkpoint
    except RankFailure:
        raise
    except RuntimeError as e:
        raise job.fail(e) from e
    finally:
        dist.destroy_process_group()
