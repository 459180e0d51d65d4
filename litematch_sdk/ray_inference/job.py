"""The driver of a distributed batch: plan, run on a Ray Data actor pool, record, summarise.

Resumable and loss-free: a pair whose files all exist and whose last result was recorded with
the same options (`options_key`: model, backend, precision, outputs, picture, predict options)
is done (every file is written atomically) and is skipped; one written with other options is
redone, its files overwritten, as the single-process batch does; the rest run through
``map_batches`` over a fixed pool of `PairPredictor` actors. Ray restarts a dead actor
(``max_restarts``) and reruns the batches it held (``max_task_retries``); a retried pair rewrites
the same files, atomically, so each output exists once and whole. Pairs that fail on bad input are
recorded and the job goes on.
"""
from __future__ import annotations

import contextlib
import hashlib
import ipaddress
import json
import math
import os
import sys
import time
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from ..core.caller import warn
from ..geometry.pointcloud import DEPTH_EXTENSIONS
from ..io import DISPARITY_EXTENSIONS, SAVE_FORMATS
from ..io.pairing import Pair, check_names, dir_pairs, read_manifest
from ..runtime.result_files import batch_suffix
from .ray_import import import_ray
from .reaper import start_reaper, stop_reaper
from .results import ResultsLog, last_options, last_status, normalise
from .worker import RESULT_COLUMNS, BatchSpec, MatcherSpec, PairPredictor

#: Pairs per Ray Data block at most: a block is what a dead worker's retry redoes.
MAX_PAIRS_PER_BLOCK = 64
PairSource = str | os.PathLike | tuple[Any, Any] | Iterable[Pair | tuple[Any, ...]]


#: Ray reads this once, when it is imported: "0" makes its node IP the loopback address on any
#: platform (Ray's default on macOS and Windows, where it guards multi-node clusters), and then every
#: process of a local instance (GCS, raylet, agents, workers) listens on 127.0.0.1 only. On Linux
#: Ray otherwise uses the machine's address (`_node_ip_address="127.0.0.1"` and
#: `ray start --node-ip-address 127.0.0.1` are replaced by it) and listens there and on `::`.
RAY_LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
RAY_EXPOSED_WARNING = ("Ray's local instance listens on {ip} (and ::), which other machines may reach, and its "
                       "ports take any client by default: set {env}=0 before Ray is imported, or firewall them; "
                       "see docs/distributed.md")


class DistributedError(RuntimeError):
    """The Ray job could not start or was stopped (the results recorded so far are kept)."""


class RayExposedWarning(UserWarning):
    """A local Ray instance started by this job is not confined to loopback."""


@dataclass
class JobSummary:
    """How a run went: counts, wall time, where the results are, and each failure's record."""

    total: int
    ok: int = 0
    failed: int = 0
    skipped: int = 0
    seconds: float = 0.0
    results: Path | None = None
    unpaired: list[str] = field(default_factory=list)
    failures: list[dict[str, Any]] = field(default_factory=list)

    @property
    def pairs_per_second(self) -> float:
        done = self.ok + self.failed
        return done / self.seconds if self.seconds > 0 else math.nan

    @property
    def exit_code(self) -> int:
        """0 when every pair has complete outputs, 1 when a pair failed or an image had no partner."""
        return int(bool(self.failed or self.unpaired))


def _as_pairs(source: PairSource) -> tuple[list[Pair], list[str]]:
    if isinstance(source, (str, os.PathLike)):
        return read_manifest(source), []
    if isinstance(source, tuple) and len(source) == 2 and all(Path(s).is_dir() for s in source):
        return dir_pairs(Path(source[0]), Path(source[1]))
    return [p if isinstance(p, Pair) else Pair.of(*p) for p in source], []


def _checked(batch: BatchSpec, out_dir: Path) -> BatchSpec:
    """`batch` writing into `out_dir`, its extensions normalised (``pfm`` -> ``.pfm``) and checked."""
    if (batch.depth is not None or batch.ply) and batch.options.rig is None:
        raise ValueError("depth and ply outputs need the calibration: pass "
                         "BatchSpec(options=PredictOptions(rig=StereoRig.from_file(...)))")
    return replace(batch, out_dir=out_dir, raw=batch_suffix(batch.raw, DISPARITY_EXTENSIONS, "raw"),
                   confidence=batch_suffix(batch.confidence, tuple(SAVE_FORMATS), "confidence"),
                   depth=batch_suffix(batch.depth, DEPTH_EXTENSIONS, "depth"))


def options_key(batch: BatchSpec, matcher: MatcherSpec) -> str:
    """A digest of everything that decides a pair's files but the folder: the matcher's arguments,
    the outputs asked for, the picture's style, predict's options and the rig's geometry."""
    o = batch.options
    opts: dict[str, Any] = {"matcher": {f.name: getattr(matcher, f.name) for f in fields(matcher)},
                            "batch": {f.name: getattr(batch, f.name) for f in fields(batch)
                                      if f.name not in ("out_dir", "options")},
                            "predict": {f.name: getattr(o, f.name) for f in fields(o)
                                        if f.name not in ("rig", "style")},
                            "style": {f.name: getattr(o.style, f.name) for f in fields(o.style)}}
    if o.rig is not None:
        r = o.rig
        opts["rig"] = {"unit": r.unit, "size": r.size, "rectified": r.rectified,
                       **{k: getattr(r, k).tolist() for k in ("K1", "D1", "K2", "D2", "R", "T")},
                       "saved": None if r.saved is None else {k: v.tolist() for k, v in sorted(r.saved.items())}}
    text = json.dumps(opts, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def plan_pairs(pairs: Sequence[Pair], batch: BatchSpec, recorded: dict[str, str | None] | None = None,
               options: str | None = None) -> tuple[list[Pair], list[Pair]]:
    """(to do, already complete): a pair is complete when every file it writes exists and, when
    `options` is given, `recorded` (name -> the options key of its last result) has that key."""
    todo, done = [], []
    for p in pairs:
        same = options is None or (recorded or {}).get(p.name) == options
        (done if same and batch.targets(p.name).complete() else todo).append(p)
    return todo, done


@contextlib.contextmanager
def _loopback_ray(address: str | None) -> Iterator[None]:
    """For a local instance, import and start Ray with `RAY_LOOPBACK_ENV`=0 (unless set already),
    so that it listens on loopback only; the variable is restored afterwards (the processes Ray
    started keep it). No effect when Ray was imported before: it has read the variable then."""
    if address not in (None, "local") or RAY_LOOPBACK_ENV in os.environ or "ray" in sys.modules:
        yield
        return
    os.environ[RAY_LOOPBACK_ENV] = "0"
    try:
        yield
    finally:
        os.environ.pop(RAY_LOOPBACK_ENV, None)


@contextlib.contextmanager
def _ray_session(address: str | None) -> Iterator[Any]:
    """Ray for one job: joined or started (`_connect`), shut down after it when this call started
    it; a local instance it started is watched by `reaper` meanwhile, which ends the instance's
    processes if the driver dies without shutting it down (SIGKILL, OOM kill)."""
    with _loopback_ray(address):
        ray = import_ray()
        started = _connect(ray, address)
    reaper = None
    try:
        if started and address in (None, "local"):
            reaper = start_reaper(ray.get_runtime_context().get_session_name())
        yield ray
    finally:
        if started:
            ray.shutdown()
        if reaper is not None:
            stop_reaper(reaper)


def _connect(ray: Any, address: str | None) -> bool:
    """Join or start Ray; True when this call started it (and so shuts it down). A local instance
    this call started whose node IP is not loopback gets a `RayExposedWarning`."""
    if ray.is_initialized():
        return False
    try:
        ray.init(address=address)          # "local" starts a new instance, "auto" joins this machine's
    except Exception as e:
        raise DistributedError(f"could not {'start' if address in (None, 'local') else 'join'} Ray "
                               f"(address {address!r}): {type(e).__name__}: {e}") from e
    if address in (None, "local"):
        ip = ray.util.get_node_ip_address()
        if not _is_loopback(ip):
            warn(RAY_EXPOSED_WARNING.format(ip=ip, env=RAY_LOOPBACK_ENV), RayExposedWarning)    # at the caller
    return True


def _is_loopback(ip: str) -> bool:
    try:
        return ipaddress.ip_address(ip).is_loopback
    except ValueError:
        return ip == "localhost"


def _check_cpus(ray: Any, workers: int, cpus_per_worker: int, local: bool) -> None:
    have, need = ray.cluster_resources().get("CPU", 0), workers * cpus_per_worker
    if need > have and local:
        raise DistributedError(f"{workers} workers x {cpus_per_worker} CPUs need {need} CPUs but this Ray "
                               f"instance has {have:g}: lower --workers or --cpus-per-worker")


def _last_line(e: BaseException) -> str:
    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
    return lines[-1] if lines else type(e).__name__


def _dataset(ray: Any, todo: list[Pair], batch: BatchSpec, matcher: MatcherSpec, workers: int,
             cpus_per_worker: int, max_restarts: int, max_task_retries: int) -> Any:
    rows = [{"name": p.name, "left": str(p.left.absolute()), "right": str(p.right.absolute())} for p in todo]
    blocks = max(min(len(rows), workers * 4), math.ceil(len(rows) / MAX_PAIRS_PER_BLOCK))
    ray.data.DataContext.get_current().enable_progress_bars = False      # the caller draws one bar per pair
    with warnings.catch_warnings():
        # Ray 2.61 deprecates actor options passed as **ray_remote_args with no named replacement
        # yet for these two; the extra pins ray < 2.64, where they are still read.
        warnings.filterwarnings("ignore", message=".*ray_remote_args. is deprecated")
        return ray.data.from_items(rows, override_num_blocks=blocks).map_batches(
            PairPredictor, batch_size=1, batch_format="numpy",
            fn_constructor_kwargs={"matcher": matcher, "batch": batch, "threads": cpus_per_worker},
            compute=ray.data.ActorPoolStrategy(size=workers), num_cpus=cpus_per_worker,
            num_gpus=1 if str(matcher.device).startswith("cuda") else None,
            max_restarts=max_restarts, max_task_retries=max_task_retries)


def infer_pairs(source: PairSource, batch: BatchSpec, matcher: MatcherSpec = MatcherSpec(), *,
                workers: int = 2, cpus_per_worker: int = 1, address: str | None = None,
                max_restarts: int = -1, max_task_retries: int = 3, results: Path | None = None,
                on_result: Callable[[dict[str, Any]], None] | None = None) -> JobSummary:
    """Predict every pair of `source` on Ray and write its files into ``batch.out_dir``.

    `source` is a CSV/JSONL manifest path, a ``(left_dir, right_dir)`` tuple of folders, or a
    list of `Pair` / ``(left, right[, name])``. `address`: None or "local" starts Ray here,
    "auto" joins the running cluster, anything else is a cluster address; an already running
    ``ray.init`` is used as it is. `workers` actors each reserve `cpus_per_worker` CPUs (and
    run that many threads; one GPU each with ``device="cuda"``). An actor that dies is
    restarted up to `max_restarts` times (-1: always) and its batches retried up to
    `max_task_retries` times. Results go to `results` (default ``out_dir/results.jsonl``);
    `on_result` sees every record, skipped ones included. Input and Ray errors raise before
    any pair runs; a stopped job raises `DistributedError` after recording what finished.
    """
    out_dir = Path(batch.out_dir).absolute()
    batch = _checked(batch, out_dir)
    pairs, unpaired = _as_pairs(source)
    check_names(pairs, out_dir)
    results = results or out_dir / "results.jsonl"
    key = options_key(batch, matcher)
    todo, done = plan_pairs(pairs, batch, last_options(results), key)
    summary = JobSummary(total=len(pairs), skipped=len(done), results=results, unpaired=unpaired)
    previous = last_status(summary.results)
    t0 = time.perf_counter()
    with ResultsLog(summary.results) as log:
        for p in done:
            record = {"name": p.name, "left": str(p.left), "right": str(p.right), "status": "skipped",
                      "options": key}
            if previous.get(p.name) not in ("ok", "skipped"):     # complete on disk, but never recorded
                log.append(record)
            if on_result:
                on_result(record)
        if todo:
            _run(todo, batch, matcher, log, summary, on_result, workers=workers, cpus_per_worker=cpus_per_worker,
                 address=address, max_restarts=max_restarts, max_task_retries=max_task_retries, options=key)
    summary.seconds = time.perf_counter() - t0
    return summary


def _run(todo: list[Pair], batch: BatchSpec, matcher: MatcherSpec, log: ResultsLog, summary: JobSummary,
         on_result: Callable[[dict[str, Any]], None] | None, *, workers: int, cpus_per_worker: int,
         address: str | None, max_restarts: int, max_task_retries: int, options: str | None = None) -> None:
    with _ray_session(address) as ray:
        _check_cpus(ray, workers, cpus_per_worker, local=address in (None, "local"))
        ds = _dataset(ray, todo, batch, matcher, workers, cpus_per_worker, max_restarts, max_task_retries)
        try:
            for row in ds.iter_rows():
                record = {**normalise({c: row[c] for c in RESULT_COLUMNS}), "options": options}
                log.append(record)
                if record["status"] == "ok":
                    summary.ok += 1
                else:
                    summary.failed += 1
                    summary.failures.append(record)
                if on_result:
                    on_result(record)
        except ray.exceptions.RayError as e:
            recorded = summary.ok + summary.failed
            raise DistributedError(f"the Ray job stopped after {recorded} of {len(todo)} pairs: {_last_line(e)}; "
                                   f"what finished is recorded in {summary.results}: rerun to resume") from e
