"""The accuracy contract of a reduced precision, for any backend x precision, written as a table.

A precision (bf16, f16, int8) is *within contract* when, on the held-out synthetic set and on the
real Middlebury pair, each of EPE moves by at most 0.03 px and Bad-1, Bad-2 and D1 by at most 0.3
points against the same graph in f32 (both against ground truth, aggregated as ``litematch eval``
does), and no pixel of the bundled sample becomes non-finite (`CONTRACT`). The f32 fidelity
(mean, median and max |d - d_f32|, and the share of that mean carried by pixels moved > 1 px) is
reported beside it. Each row says the precision the runtime actually compiled: a bf16 or f16 asked
for where the CPU lacks it runs f32 and is marked ``not native``, not counted as a candidate.

int8 rows run a quantised graph (``--int8-graph``, e.g. from `benchmarks/int8_quantisation.py`)
on each graph runtime at an f32 inference precision, against the f32 graph of the same weights.
With ``--speed-size`` every f32 reference and native candidate is timed interleaved with onnxruntime
f32 on one procedural pair, and the fastest within contract is named (what the `auto` table records). The table goes to
``<out>/precision-contract-<cpu class>-<date>.json`` and ``.csv``:

    python benchmarks/precision_contract.py --backend all --precision bf16,f16 --speed-size 384x1248
    python benchmarks/precision_contract.py --backend openvino --precision int8 --int8-graph runs/int8/base-int8.onnx
"""
from __future__ import annotations

import argparse
import csv
import datetime
import json
import os
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from litematch_sdk import StereoMatcher
from litematch_sdk.core.hardware import cpu_name, speed_flags
from litematch_sdk.core.precision import CONTRACT, cpu_class, native
from litematch_sdk.data.datasets import open_dataset
from litematch_sdk.data.synthetic import heldout_set, render_pair
from litematch_sdk.evaluation.latency import parse_size
from litematch_sdk.evaluation.metrics import aggregate, error_counts
from litematch_sdk.io import load_image

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples" / "data"
BACKENDS = ("torch", "onnxruntime", "openvino")
METRICS = ("epe", "bad1", "bad2", "d1")


def eval_sets(real: Path, heldout: int, size: tuple[int, int]) -> dict[str, list[Any]]:
    """The held-out synthetic set (as ``litematch eval --dataset synthetic``) and the real pair
    (as ``litematch eval --dataset middlebury --root runs/middlebury-real``), written from
    scikit-image's offline copy (as `litematch data middlebury` does) when `real` does not exist."""
    if not real.is_dir():
        from litematch_sdk.data.middlebury_sample import write_motorcycle

        try:
            write_motorcycle(real)
        except ImportError as e:
            raise SystemExit(str(e)) from None
    return {f"synthetic held-out x{heldout} {size[0]}x{size[1]}": heldout_set(heldout, *size),
            "real pair (Middlebury Motorcycle-quarter)": list(open_dataset("middlebury", real))}


def matcher(model: str, backend: str, precision: str, int8_graph: Path | None, threads: int) -> StereoMatcher:
    """`model` on `backend` in `precision`; int8 is `int8_graph` (.onnx, or an OpenVINO .xml) at an f32
    inference precision."""
    if precision == "int8" and int8_graph.suffix == ".xml":
        from litematch_sdk.backends.openvino_backend import OpenVinoBackend

        return StereoMatcher.from_backend(OpenVinoBackend(int8_graph, "f32", threads, None), model=str(int8_graph))
    if precision == "int8":
        return StereoMatcher(str(int8_graph), backend=backend, precision="f32", threads=threads)
    return StereoMatcher(model, backend=backend, precision=precision, threads=threads)


def runs_int8(backend: str, graph: Path) -> bool:
    """Whether `backend` runs the int8 `graph`: a QDQ .onnx on the graph runtimes, an IR .xml on OpenVINO."""
    return backend == "openvino" if graph.suffix == ".xml" else backend != "torch"


def disparities(m: StereoMatcher, sets: dict[str, list[Any]]) -> dict[str, list[np.ndarray]]:
    return {name: [m.predict(s.left, s.right).disparity for s in pairs] for name, pairs in sets.items()}


def compare(ref: list[np.ndarray], test: list[np.ndarray], pairs: list[Any]) -> dict[str, Any]:
    """Ground-truth metrics of both, their changes, whether each is within `CONTRACT`, and the f32 fidelity."""
    m_ref, m_test = ({k: v for k, v in aggregate([error_counts(d, s.disp, s.valid) for d, s in zip(ds, pairs)]).items()
                      if k in METRICS} for ds in (ref, test))
    change = {k: m_test[k] - m_ref[k] for k in METRICS}
    delta = np.concatenate([np.abs(a - b).ravel() for a, b in zip(test, ref)])
    flips = delta > 1
    return {"f32": m_ref, "reduced": m_test, "change": change,
            "within": all(abs(change[k]) <= CONTRACT[k] for k in METRICS),
            "fidelity": {"mean_abs_delta_px": float(delta.mean()), "median_abs_delta_px": float(np.median(delta)),
                         "max_abs_delta_px": float(delta.max()), "pixels_moved_over_1px_pct": float(100 * flips.mean()),
                         "their_share_of_mean_pct": float(100 * delta[flips].sum() / max(delta.sum(), 1e-12))}}


def compare_sets(ref: dict[str, list[np.ndarray]], test: dict[str, list[np.ndarray]], sets: dict[str, list[Any]]
                 ) -> dict[str, dict[str, Any]]:
    """`compare` per set of `sets` (the disparities of `disparities`)."""
    return {name: compare(ref[name], test[name], sets[name]) for name in sets}


def nonfinite_on_sample(m: StereoMatcher) -> int:
    """Non-finite disparities on the bundled sample pair, at its full size."""
    d = m.predict(load_image(EXAMPLES / "left.png"), load_image(EXAMPLES / "right.png")).disparity
    return int((~np.isfinite(d)).sum())


def interleaved(matchers: dict[str, StereoMatcher], size: tuple[int, int], rounds: int) -> dict[str, float]:
    """Median seconds per prediction of each matcher on one procedural pair at `size`: a warm-up
    each, then `rounds` rounds running each once in turn, so a load change hits all alike."""
    pair = render_pair(0, *size)
    times: dict[str, list[float]] = {k: [] for k in matchers}
    for m in matchers.values():
        m.predict(pair.left, pair.right)
    for _ in range(rounds):
        for k, m in matchers.items():
            t0 = time.perf_counter()
            m.predict(pair.left, pair.right)
            times[k].append(time.perf_counter() - t0)
    return {k: float(np.median(v)) for k, v in times.items()}


def measure(args: argparse.Namespace) -> dict[str, Any]:
    sets = eval_sets(args.real, args.heldout, args.heldout_size)
    backends = BACKENDS if args.backend == "all" else tuple(args.backend.split(","))
    rows, timed, within = [], {}, set()
    for backend in backends:
        full = matcher(args.model, backend, "f32", None, args.threads)
        ref = disparities(full, sets)
        timed[f"{backend} f32"] = full
        within.add(f"{backend} f32")
        for precision in args.precision.split(","):
            if precision == "int8" and not runs_int8(backend, args.int8_graph):
                continue
            if not native(precision):                     # emulated (torch) or compiled f32 (OpenVINO)
                rows.append({"backend": backend, "precision": precision, "compiled": "f32 or emulated",
                             "native": False})
                print(json.dumps(summary(rows[-1])), flush=True)
                continue
            m = matcher(args.model, backend, precision, args.int8_graph, args.threads)
            ran = "int8" if precision == "int8" else m.info["precision"]
            row: dict[str, Any] = {"backend": backend, "precision": precision, "compiled": ran,
                                   "native": ran == precision}
            if row["native"]:
                test = disparities(m, sets)
                row["sets"] = compare_sets(ref, test, sets)
                row["nonfinite_on_sample"] = nonfinite_on_sample(m)
                row["within_contract"] = row["nonfinite_on_sample"] == 0 and all(
                    s["within"] for s in row["sets"].values())
                timed[f"{backend} {precision}"] = m
                if row["within_contract"]:
                    within.add(f"{backend} {precision}")
            rows.append(row)
            print(json.dumps(summary(row)), flush=True)
    out: dict[str, Any] = {"rows": rows}
    if args.speed_size is not None:
        if "onnxruntime f32" not in timed:
            timed["onnxruntime f32"] = matcher(args.model, "onnxruntime", "f32", None, args.threads)
        med = interleaved(timed, args.speed_size, args.rounds)
        out["speed"] = {"size": "x".join(map(str, args.speed_size)), "rounds": args.rounds, "median_s": med,
                        "x_onnxruntime_f32": {k: med["onnxruntime f32"] / v for k, v in med.items()}}
        best = max(((k, v) for k, v in out["speed"]["x_onnxruntime_f32"].items() if k in within), key=lambda kv: kv[1])
        out["fastest_within_contract"] = {"choice": best[0], "x_onnxruntime_f32": best[1]}
    return out


def summary(row: dict[str, Any]) -> dict[str, Any]:
    """One line per row: the verdict, the worst change per metric and the worst mean |delta d|."""
    if not row["native"]:
        return {k: row[k] for k in ("backend", "precision")} | {"verdict": "not native on this CPU: not a candidate"}
    worst = {k: max((s["change"][k] for s in row["sets"].values()), key=abs) for k in METRICS}
    return {k: row[k] for k in ("backend", "precision")} | {
        "within_contract": row["within_contract"], "worst_change": {k: round(v, 4) for k, v in worst.items()},
        "mean_abs_delta_px": round(max(s["fidelity"]["mean_abs_delta_px"] for s in row["sets"].values()), 4),
        "nonfinite_on_sample": row["nonfinite_on_sample"]}


def write(out: dict[str, Any], folder: Path) -> Path:
    """`out` as JSON and one CSV row per (backend, precision, set) under `folder`; the JSON's path."""
    folder.mkdir(parents=True, exist_ok=True)
    stem = folder / f"precision-contract-{out['machine']['cpu_class']}-{out['date']}"
    stem.with_suffix(".json").write_text(json.dumps(out, indent=1) + "\n")
    with stem.with_suffix(".csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["backend", "precision", "compiled", "set", *(f"{k}_f32" for k in METRICS),
                    *(f"{k}_change" for k in METRICS), "within", "mean_abs_delta_px", "nonfinite_on_sample"])
        for r in out["rows"]:
            for name, s in r.get("sets", {}).items():
                w.writerow([r["backend"], r["precision"], r["compiled"], name, *(f"{s['f32'][k]:.4f}" for k in METRICS),
                            *(f"{s['change'][k]:+.4f}" for k in METRICS), s["within"],
                            f"{s['fidelity']['mean_abs_delta_px']:.4f}", r["nonfinite_on_sample"]])
            if not r["native"]:
                w.writerow([r["backend"], r["precision"], r["compiled"], "not native on this CPU"] + [""] * 11)
    return stem.with_suffix(".json")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="base", help="manifest name, .pt or .onnx (the f32 reference)")
    ap.add_argument("--backend", default="all", help=f"comma-separated, of {', '.join(BACKENDS)}, or all")
    ap.add_argument("--precision", default="bf16,f16", help="comma-separated, of bf16, f16, int8")
    ap.add_argument("--int8-graph", type=Path, default=None, help="the quantised .onnx graph int8 rows run")
    ap.add_argument("--real", type=Path, default=ROOT / "runs/middlebury-real", help="the real pair's root")
    ap.add_argument("--heldout", type=int, default=16, help="held-out synthetic pairs")
    ap.add_argument("--heldout-size", type=parse_size, default=(256, 512))
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--speed-size", type=parse_size, default=None, help="time the candidates at HxW (off: none)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--out", type=Path, default=ROOT / "docs/results")
    args = ap.parse_args(argv)
    if not set(args.precision.split(",")) <= {"bf16", "f16", "int8"}:
        ap.error("--precision: comma-separated, of bf16, f16, int8")
    if "int8" in args.precision.split(",") and args.int8_graph is None:
        ap.error("--precision int8 needs --int8-graph PATH (benchmarks/int8_quantisation.py writes one)")
    if args.backend != "all" and not set(args.backend.split(",")) <= set(BACKENDS):
        ap.error(f"--backend: comma-separated, of {', '.join(BACKENDS)}, or all")
    load = os.getloadavg()
    out = {"date": datetime.date.today().isoformat(),
           "command": shlex.join(["python", "benchmarks/precision_contract.py", *(argv or sys.argv[1:])]),
           "machine": {"cpu": cpu_name(), "cpu_class": cpu_class(), "flags": speed_flags(), "threads": args.threads,
                       "loadavg_start": load[0]},
           "contract": CONTRACT, "model": args.model,
           "int8_graph": None if args.int8_graph is None else str(args.int8_graph), **measure(args)}
    out["machine"]["loadavg_end"] = os.getloadavg()[0]
    print(f"wrote {write(out, args.out)}")


if __name__ == "__main__":
    main()
