"""How much memory one prediction needs, estimated before anything large is allocated.

The network's working memory grows with the padded pixel count it runs at; decoding and
converting the two views grows with the input's pixel count. Both are checked against the
memory this machine has free (``MemAvailable``, and a cgroup limit when one is set;
``$LITEMATCH_MEMORY_LIMIT_MB`` overrides it), so a 16000x16000 image or ``scale=50`` is refused
with the largest size that fits instead of ending in an out-of-memory crash.

The constants bound ``litematch bench`` peaks from above: peak RSS over one run minus the RSS
after setup (weights and runtime), one thread, random weights, measured on this project's 2-core
machine for both variants on torch and onnxruntime at 128x256 to 768x1536 and for base on OpenVINO
(f32, bf16) to 512x1024 (`ESTIMATE_SOURCE`). The worst per-pixel cost was onnxruntime's, 1,683
(base) and 1,735 (IR) MB per megapixel at 512x1024 (OpenVINO f32: 1,347); larger sizes cost less
per pixel (1,138 at 768x1536), so the estimate errs on the safe side there.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

Size = tuple[int, int]          # (height, width)
MB = 2 ** 20

#: Network working memory, MB per padded megapixel (the worst of both variants and backends).
NETWORK_MB_PER_MPX = 1750.0
#: Fixed working memory of one run beyond the per-pixel part (MB).
NETWORK_MB_FIXED = 40.0
#: Decoding one view and bringing it to the network: bytes per input pixel (tracemalloc peak of
#: `stereo_input.load_pair`: 21-24 per view; the resized, padded network copy adds up to 12).
INPUT_BYTES_PER_PIXEL = 40
#: Where the constants come from (also quoted in README's "Limits" section).
ESTIMATE_SOURCE = ("litematch bench --variant base|ir --backend all --sizes 128x256,256x512,512x1024,768x1536 "
                   "--warmup 0 --runs 1 --threads 1 --json peaks.json")
LIMIT_ENV = "LITEMATCH_MEMORY_LIMIT_MB"


class MemoryLimitError(ValueError):
    """A prediction whose estimated memory exceeds what is free; the message gives the size that fits."""


def network_mb(padded: Size) -> float:
    """Estimated working memory (MB) of the network at a padded size, either variant."""
    return NETWORK_MB_FIXED + NETWORK_MB_PER_MPX * padded[0] * padded[1] / 1e6


def input_mb(size: Size) -> float:
    """Estimated memory (MB) of decoding and converting both views of a pair of `size`."""
    return 2 * size[0] * size[1] * INPUT_BYTES_PER_PIXEL / MB


def _cgroup_free_mb() -> float | None:
    root = Path("/sys/fs/cgroup")
    try:
        limit = (root / "memory.max").read_text().strip()
        if limit == "max":
            return None
        return (int(limit) - int((root / "memory.current").read_text())) / MB
    except (OSError, ValueError):
        return None


def _meminfo_free_mb() -> float | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) / 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def free_mb() -> float | None:
    """Memory a prediction may use (MB): ``$LITEMATCH_MEMORY_LIMIT_MB``, else the free memory
    of this machine and its cgroup; None where it cannot be read (the check is then skipped)."""
    env = os.environ.get(LIMIT_ENV)
    if env:
        try:
            return float(env)
        except ValueError:
            raise MemoryLimitError(f"${LIMIT_ENV}={env!r} is not a number of megabytes; set it to e.g. 4000 "
                                   "or unset it") from None
    found = [v for v in (_meminfo_free_mb(), _cgroup_free_mb()) if v is not None]
    return min(found) if found else None


@dataclass(frozen=True)
class Need:
    """Estimated memory (MB) of one prediction, by part."""

    inputs: float
    network: float

    @property
    def total(self) -> float:
        return self.inputs + self.network


def _fmt(size: Size) -> str:
    return f"{size[1]}x{size[0]}"


def largest_fitting_side(input_size: Size, free: float, multiple: int) -> int:
    """The largest ``max_side`` at which a pair of `input_size` fits in `free` MB (0 if none)."""
    side = max(input_size)
    budget = free - input_mb(input_size)

    def fits(s: int) -> bool:
        f = s / side
        padded = tuple(math.ceil(max(1, round(d * f)) / multiple) * multiple for d in input_size)
        return network_mb(padded) <= budget  # type: ignore[arg-type]

    lo, hi = 0, 16 * side
    while lo < hi:                   # the largest s with fits(s); fits is monotone in s
        mid = (lo + hi + 1) // 2
        lo, hi = (mid, hi) if fits(mid) else (lo, mid - 1)
    return lo


def check_memory(input_size: Size, padded: Size, *, multiple: int, min_side: int) -> Need:
    """The estimated need of a prediction; `MemoryLimitError` when it exceeds `free_mb`."""
    need = Need(inputs=input_mb(input_size), network=network_mb(padded))
    free = free_mb()
    if free is None or need.total <= free:
        return need
    what = (f"a {_fmt(input_size)} pair run at {_fmt(padded)} (padded) needs about {need.total:,.0f} MB "
            f"({need.inputs:,.0f} MB to decode the images, {need.network:,.0f} MB for the network) but only "
            f"{free:,.0f} MB is free")
    if need.inputs >= free:
        raise MemoryLimitError(f"{what}: even decoding the images does not fit; shrink the image files first "
                               f"(e.g. with OpenCV's cv2.resize) or free memory")
    side = largest_fitting_side(input_size, free, multiple)
    if side < min_side:
        raise MemoryLimitError(f"{what}; no network size of at least {min_side} px fits: free memory first")
    raise MemoryLimitError(f"{what}; the largest size that fits is a longest side of {side} px: pass "
                           f"max_side={side} (CLI: --max-side {side}), or a scale of at most "
                           f"{side / max(input_size):.3g}")
