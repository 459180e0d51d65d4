"""A watchdog for the local Ray instance a job starts: when the driver dies, even by SIGKILL, it
ends that instance's processes (Linux).

Ray ties the processes the driver starts to it (``PR_SET_PDEATHSIG``), but not the raylet's
children: its two agents outlive a killed driver by a minute (they wait 60 s to report the
raylet's death to the dead GCS). The watchdog runs this file as a script (standard library only)
in a session of its own, so a signal to the driver's process group misses it. While its parent
lives it records the instance's processes: a child of the driver whose command line names the
Ray session, and that child's descendants, each with its start time. When its parent changes it
sends SIGTERM to those still running with the recorded start time (a reused pid is not one),
and SIGKILL to what is left after `GRACE_S`. A normal exit stops it first (`stop_reaper`).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

POLL_S = 0.5
GRACE_S = 2.0
#: (pid, start time in clock ticks since boot): one process, whatever reuses its pid later.
Proc = tuple[int, int]


def start_reaper(session: str) -> subprocess.Popen[bytes] | None:
    """Watch the processes of Ray session `session` this process started; None off Linux, where
    Ray's own reaper ends the driver's process group when the driver dies."""
    if not sys.platform.startswith("linux"):
        return None
    reaper = subprocess.Popen([sys.executable, "-I", "-S", os.path.abspath(__file__), str(os.getpid()), session],
                              stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                              start_new_session=True)
    with reaper.stdout:
        reaper.stdout.readline()                  # it has recorded the instance: a kill from now on is covered
    return reaper


def stop_reaper(reaper: subprocess.Popen[bytes]) -> None:
    """Stop a watchdog whose Ray instance was shut down."""
    reaper.kill()
    reaper.wait()


def _table() -> dict[int, tuple[int, int]]:
    """pid -> (parent pid, start time) of every running process (zombies left out)."""
    out = {}
    for name in os.listdir("/proc"):
        if name.isdigit():
            try:
                with open(f"/proc/{name}/stat", "rb") as f:
                    stat = f.read().rsplit(b")", 1)[1].split()
            except OSError:
                continue
            if stat[0] != b"Z":
                out[int(name)] = (int(stat[1]), int(stat[19]))
    return out


def _cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().decode(errors="replace")
    except OSError:
        return ""


def session_processes(driver: int, session: str, table: dict[int, tuple[int, int]]) -> set[Proc]:
    """The processes of Ray session `session` under `driver`: its children that name the session
    (GCS, raylet, dashboard, monitors) and all their descendants (agents, workers)."""
    children: dict[int, list[int]] = {}
    for pid, (ppid, _) in table.items():
        children.setdefault(ppid, []).append(pid)
    todo = [p for p in children.get(driver, []) if p != os.getpid() and session in _cmdline(p)]
    found = set()
    while todo:
        pid = todo.pop()
        found.add((pid, table[pid][1]))
        todo.extend(children.get(pid, []))
    return found


def _running(procs: set[Proc], table: dict[int, tuple[int, int]]) -> set[Proc]:
    return {(pid, start) for pid, start in procs if table.get(pid, (0, -1))[1] == start}


def reap(procs: set[Proc]) -> None:
    """SIGTERM the `procs` still running, then SIGKILL those left after `GRACE_S`."""
    for sig, grace in ((signal.SIGTERM, GRACE_S), (signal.SIGKILL, GRACE_S)):
        for pid, _ in _running(procs, _table()):
            try:
                os.kill(pid, sig)
            except OSError:
                pass
        deadline = time.monotonic() + grace
        while _running(procs, _table()) and time.monotonic() < deadline:
            time.sleep(0.1)


def watch(driver: int, session: str) -> None:
    """Record `session`'s processes while `driver` is this process's parent (the first time before
    telling `start_reaper`), then reap them."""
    procs = session_processes(driver, session, _table())
    print("recorded", flush=True)
    while os.getppid() == driver:
        time.sleep(POLL_S)
        table = _table()
        procs = _running(procs, table) | session_processes(driver, session, table)
    reap(procs)


if __name__ == "__main__":
    watch(int(sys.argv[1]), sys.argv[2])
