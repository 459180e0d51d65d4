"""The speed targets' table on a quiet machine, in one command (about 4 minutes on 2 AVX2 cores).

Runs, at 2 threads (``--threads``):

1. ``litematch bench --variant base --backend all --size 384x1248 --warmup 1 --runs 5 --baseline sgbm``:
   median per backend, its ratio to onnxruntime f32 and to the matmul floor;
2. ``litematch bench --variant base --backend openvino --sizes 256x512,384x1248,736x1280,1088x1920
   --warmup 1 --runs 3``: the latency exponent (latency ~ pixels^k) and peak memory per size;
3. this CPU class's `auto` row (`litematch_sdk.core.precision.auto_choice`) and where it is
   not one of the rows above, nothing more: a lower precision enters the table only through
   `benchmarks/precision_contract.py --speed-size`, which times it interleaved with onnxruntime f32.

and writes ``docs/results/speed-targets-<cpu class>-<date>.json`` (the bench rows) and ``.md`` (the
table, with the targets and whether each is met, and whether every run was quiet: 1-minute load at
most 0.5). ``--strict`` makes ``litematch bench`` refuse a busy machine instead of measuring it:

    python benchmarks/speed_targets.py
"""
from __future__ import annotations

import argparse
import datetime
import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from litematch_sdk.core.hardware import cpu_name
from litematch_sdk.core.precision import auto_choice, cpu_class

ROOT = Path(__file__).resolve().parents[1]
SWEEP = "256x512,384x1248,736x1280,1088x1920"
#: The targets for a CPU without native bf16 (AVX2, AVX-512), and the sweep's.
TARGETS = {"fastest_x_onnxruntime_f32": 1.8, "openvino_f32_x_floor": 1.4, "latency_exponent": 1.03,
           "peak_mem_mb_at_1088x1920": 2048}


def bench(args: list[str], threads: int, strict: bool) -> list[dict[str, Any]]:
    """`litematch bench` with `args` in a subprocess; its JSON rows."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "rows.json"
        cmd = [sys.executable, "-m", "litematch_sdk.cli", "bench", "--variant", "base", "--threads", str(threads),
               *args, "--json", str(out), *(["--strict"] if strict else [])]
        print("$", " ".join(cmd[2:]), flush=True)
        subprocess.run(cmd, check=True)
        return json.loads(out.read_text())


def one_minute(load: Any) -> float:
    """The 1-minute figure of a load average bench recorded (a list or tuple of three, or None)."""
    return float(load[0]) if load else 0.0


def report(main: list[dict[str, Any]], sweep: list[dict[str, Any]], threads: int) -> tuple[str, dict[str, Any]]:
    """The markdown table and the verdicts."""
    loads = [one_minute(r["machine"].get(k)) for r in (*main, *sweep) for k in ("loadavg_start", "loadavg_end")]
    ort = next(r["median_ms"] for r in main if r["backend"] == "onnxruntime" and r["precision"] == "f32")
    quiet = "quiet" if max(loads) <= 0.5 else "NOT quiet: compare ratios within one table only"
    lines = [f"CPU: {cpu_name()} (class {cpu_class()}), {threads} threads, 1-minute load average "
             f"{min(loads):.2f}-{max(loads):.2f} ({quiet})",
             "", "| backend | precision | median | x onnxruntime f32 | x matmul floor |", "|---|---|---|---|---|"]
    for r in main:
        floor = "-" if r.get("ratio_to_floor") is None else f"{r['ratio_to_floor']:.2f}"
        lines.append(f"| {r['backend']} | {r['precision'] or '-'} | {r['median_ms'] / 1e3:.3f} s | "
                     f"{ort / r['median_ms']:.2f} | {floor} |")
    ov = next(r for r in main if r["backend"] == "openvino" and r["precision"] == "f32")
    nets = [r for r in main if r.get("gmacs")]
    fastest = max(nets, key=lambda r: ort / r["median_ms"])
    sweep = [r for r in sweep if r["precision"] == "f32"]
    k = sweep[0].get("latency_exponent")
    peak = next((r["peak_mem_mb"] for r in sweep if r["size"] == "1088x1920"), None)
    lines += ["", "| size | median | peak memory |", "|---|---|---|"]
    lines += [f"| {r['size']} | {r['median_ms'] / 1e3:.3f} s | {r['peak_mem_mb']:.0f} MB |" for r in sweep]
    choice = auto_choice()
    verdicts = {"fastest": f"{fastest['backend']} {fastest['precision']}",
                "fastest_x_onnxruntime_f32": ort / fastest["median_ms"], "openvino_f32_x_floor": ov["ratio_to_floor"],
                "latency_exponent": k, "peak_mem_mb_at_1088x1920": peak,
                "auto": f"{choice.backend} {choice.precision}"}
    lines += ["", f"`auto` on this class: {verdicts['auto']}", "", "| target | goal | measured | met |",
              "|---|---|---|---|"]
    for key, goal in TARGETS.items():
        value = verdicts[key]
        met = value is not None and (value >= goal if key == "fastest_x_onnxruntime_f32" else value <= goal)
        shown = "-" if value is None else f"{value:.2f}"
        verdict = met if max(loads) <= 0.5 else f"{met} (not quiet: re-run quietly)"
        lines.append(f"| {key} | {'>=' if key.startswith('fastest') else '<='} {goal} | {shown} | {verdict} |")
    return "\n".join(lines) + "\n", verdicts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--strict", action="store_true", help="refuse a busy machine (else its table says not quiet)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs/results")
    args = ap.parse_args()
    main_rows = bench(["--backend", "all", "--size", "384x1248", "--warmup", "1", "--runs", "5", "--baseline", "sgbm"],
                      args.threads, args.strict)
    sweep = bench(["--backend", "openvino", "--sizes", SWEEP, "--warmup", "1", "--runs", "3"], args.threads,
                  args.strict)
    table, verdicts = report(main_rows, sweep, args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    stem = args.out / f"speed-targets-{cpu_class()}-{datetime.date.today().isoformat()}"
    stem.with_suffix(".json").write_text(json.dumps({"bench": main_rows, "sweep": sweep, "verdicts": verdicts},
                                                    indent=1) + "\n")
    stem.with_suffix(".md").write_text(table)
    print(table + f"\nwrote {stem}.md and .json")


if __name__ == "__main__":
    main()
