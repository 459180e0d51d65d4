"""What the processor can do, read without importing torch (ground floor: imports nothing of ours)."""
from __future__ import annotations

import functools
import os
import platform
import re
from pathlib import Path

#: CPU flags (Linux /proc/cpuinfo names) that mean bf16 matmuls run natively, not emulated.
NATIVE_BF16_FLAGS = ("amx_bf16", "avx512_bf16")
#: The flags that decide which kernels a CPU runs fast: vector width (AVX2, AVX-512*), int8 dot
#: products (AVX-VNNI, AVX512_VNNI) and matrix tiles (AMX*).
SPEED_FLAGS = re.compile(r"avx2|avx512\w*|amx\w*|avx_vnni\w*")


def _cpuinfo() -> str:
    try:
        return Path("/proc/cpuinfo").read_text()
    except OSError:
        return ""


def cpu_name() -> str:
    """The processor's model name from /proc/cpuinfo, else what `platform` knows."""
    m = re.search(r"^model name\s*:\s*(.+)$", _cpuinfo(), re.M)
    return m[1].strip() if m else platform.processor() or platform.machine()


@functools.lru_cache(maxsize=1)
def cpu_flags() -> frozenset[str]:
    """The flags of the first processor in /proc/cpuinfo; empty where that file does not exist."""
    for line in _cpuinfo().splitlines():
        if line.startswith("flags"):
            return frozenset(line.split(":", 1)[1].split())
    return frozenset()


def cpu_has_native_bf16() -> bool:
    """True where the CPU reports AMX-BF16 or AVX512-BF16 (bf16 autocast is then a speed-up)."""
    return any(flag in cpu_flags() for flag in NATIVE_BF16_FLAGS)


def env_threads() -> int | None:
    """The thread count ``OMP_NUM_THREADS`` asks for (its first number, as OpenMP reads "4,2"), or None
    when it is unset or not a positive integer. torch honours the variable itself; onnxruntime and
    OpenVINO do not (they take one thread per core), so their backends use this when no `threads` is given."""
    value = os.environ.get("OMP_NUM_THREADS", "").split(",")[0].strip()
    return int(value) if value.isdigit() and int(value) > 0 else None


def speed_flags() -> list[str]:
    """The flags of `SPEED_FLAGS` this CPU reports, sorted (empty where /proc/cpuinfo is missing)."""
    return sorted(f for f in cpu_flags() if SPEED_FLAGS.fullmatch(f))


def load_average() -> tuple[float, float, float] | None:
    """The 1, 5 and 15-minute load averages; None where the OS does not report them."""
    try:
        return os.getloadavg()
    except (AttributeError, OSError):
        return None
