"""The local Ray instance's watchdog: a SIGKILLed driver leaves no Ray process behind.

Before it, the raylet's two agents (ray::DashboardAgent, ray::RuntimeEnvAgent, ~166 MB) outlived a
SIGKILLed `litematch infer --ray local` by 60 s. The first tests drive the watchdog with plain
processes (no Ray); the last kills a driver that started a real local instance.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from importlib.util import find_spec
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the watchdog reads /proc")

#: A driver with one process of session "session_fake_1" (a shell that, like its child, ignores
#: SIGTERM, so only SIGKILL ends them) and one unrelated child; prints their pids, then waits.
FAKE_DRIVER = r"""
import subprocess, sys, time
from litematch_sdk.ray_inference.reaper import start_reaper, stop_reaper
ours = subprocess.Popen(["sh", "-c", "trap '' TERM; sleep 300 & wait", "session_fake_1"])
other = subprocess.Popen(["sleep", "300"])
reaper = start_reaper("session_fake_1")
print(ours.pid, other.pid, reaper.pid, flush=True)
if sys.argv[1] == "exit":
    time.sleep(2)
    stop_reaper(reaper)
    print("stopped", flush=True)
time.sleep(300)
"""

RAY_DRIVER = r"""
import time
from litematch_sdk.ray_inference.job import _ray_session
with _ray_session("local") as ray:
    print(ray.get_runtime_context().get_session_name(), flush=True)
    time.sleep(300)
"""


def processes() -> dict[int, tuple[int, int, str]]:
    """pid -> (parent pid, start time, command line) of every running process."""
    out = {}
    for name in filter(str.isdigit, os.listdir("/proc")):
        try:
            stat = Path(f"/proc/{name}/stat").read_bytes().rsplit(b")", 1)[1].split()
            cmd = Path(f"/proc/{name}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, IndexError):
            continue
        if stat[0] != b"Z":
            out[int(name)] = (int(stat[1]), int(stat[19]), cmd.strip())
    return out


def tree(root: int) -> dict[tuple[int, int], str]:
    """(pid, start time) -> command line of `root`'s descendants."""
    table, found, todo = processes(), {}, [root]
    while todo:
        parent = todo.pop()
        for pid, (ppid, start, cmd) in table.items():
            if ppid == parent and (pid, start) not in found:
                found[(pid, start)] = cmd
                todo.append(pid)
    return found


def running(procs: dict[tuple[int, int], str]) -> dict[tuple[int, int], str]:
    table = processes()
    return {k: v for k, v in procs.items() if k[0] in table and table[k[0]][1] == k[1]}


def gone_within(procs: dict[tuple[int, int], str], seconds: float) -> dict[tuple[int, int], str]:
    """Wait up to `seconds` for `procs` to end; those still running."""
    deadline = time.monotonic() + seconds
    while (left := running(procs)) and time.monotonic() < deadline:
        time.sleep(0.2)
    return left


def kill_all(procs: dict[tuple[int, int], str]) -> None:
    for pid, _ in running(procs):
        os.kill(pid, signal.SIGKILL)


def start_fake(tmp_path: Path, mode: str) -> tuple[subprocess.Popen, dict[tuple[int, int], str], list[int]]:
    drv = subprocess.Popen([sys.executable, "-c", FAKE_DRIVER, mode], stdout=subprocess.PIPE, text=True,
                           cwd=tmp_path)
    pids = [int(p) for p in drv.stdout.readline().split()]
    time.sleep(1.0)                                 # the shell starts its sleep, which the next 0.5 s poll records
    return drv, tree(drv.pid), pids


def test_the_watchdog_ends_only_its_session_when_the_driver_is_killed(tmp_path: Path) -> None:
    drv, procs, (ours, other, reaper) = start_fake(tmp_path, "kill")
    try:
        session = {k: v for k, v in procs.items() if k[0] != other}
        assert len(session) == 3 and any(k[0] == ours for k in session), procs   # shell, its sleep, the watchdog
        drv.send_signal(signal.SIGKILL)
        drv.wait()
        assert gone_within(session, 15) == {}                  # SIGTERM ignored: SIGKILL after the grace
        assert running({k: v for k, v in procs.items() if k[0] == other})     # not of the session
    finally:
        drv.kill()
        drv.wait()
        kill_all(procs)


def test_a_stopped_watchdog_touches_nothing(tmp_path: Path) -> None:
    drv, procs, (ours, other, reaper) = start_fake(tmp_path, "exit")
    try:
        assert drv.stdout.readline().strip() == "stopped"
        assert reaper not in processes()
        drv.send_signal(signal.SIGKILL)
        drv.wait()
        time.sleep(1.0)
        assert len(running(procs)) == 3                         # the shell, its sleep and the other child
    finally:
        drv.kill()
        drv.wait()
        kill_all(procs)


@pytest.mark.skipif(find_spec("ray") is None, reason="ray is not installed: pip install 'litematch-sdk[ray]'")
def test_a_sigkilled_driver_leaves_no_ray_process(tmp_path: Path) -> None:
    """Every process under a driver that started a local instance ends within 15 s of its SIGKILL."""
    env = {k: v for k, v in os.environ.items() if k != "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"}
    with open(tmp_path / "driver.err", "w") as err:
        drv = subprocess.Popen([sys.executable, "-c", RAY_DRIVER], stdout=subprocess.PIPE, stderr=err, text=True,
                               env={**env, "OMP_NUM_THREADS": "1"}, cwd=tmp_path)
    procs: dict[tuple[int, int], str] = {}
    try:
        session = drv.stdout.readline().strip()
        assert session.startswith("session_"), (tmp_path / "driver.err").read_text()[-3000:]
        deadline = time.monotonic() + 45
        while not any("RuntimeEnvAgent" in c for c in tree(drv.pid).values()):
            assert time.monotonic() < deadline, tree(drv.pid)
            time.sleep(0.2)
        time.sleep(1.0)                             # an agent started after the watchdog's first record: its next poll
        procs = tree(drv.pid)
        assert {"raylet", "gcs_server", "reaper.py"} <= {w for c in procs.values() for w in c.replace("/", " ").split()}
        drv.send_signal(signal.SIGKILL)
        drv.wait()
        assert gone_within(procs, 15) == {}
    finally:
        drv.kill()
        drv.wait()
        kill_all(procs)
