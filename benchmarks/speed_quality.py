"""Speed against quality on one machine, in one run: EPE and Bad-2 against latency per pair for a model
at several scales (and any extra models), with OpenCV SGBM's point, on the real pair and the
synthetic held-out set.

    litematch data middlebury --out runs/middlebury-real      # needs scikit-image
    python benchmarks/speed_quality.py --model base --extra ir --real-root runs/middlebury-real \\
        --out runs/speed-quality --threads 2

What is measured, so a point can be read without the code:

- Each method runs through `StereoMatcher.predict` with `PredictOptions(scale=s)` (the network at
  s times the input size, the disparity brought back to full resolution), as a user calls it;
  SGBM is `evaluation.baselines.sgbm_disparity` (as `litematch eval --baseline sgbm`).
- Latency is the median wall time of one `predict` per pair over the set, after one untimed
  warm-up pair per method and scale (graph compilation is not counted); quality is EPE (px) and
  Bad-2 (% of pixels off by more than 2 px) over every valid pixel, the mean over images.
- The real pair is Middlebury 2014's Motorcycle at quarter size (`litematch data middlebury`); the
  synthetic set is `litematch_sdk.data.synthetic.heldout_set` (seeds never drawn in training).
- Every method runs one after another in the same process, so a load change between them moves
  the comparison: the machine (CPU model, speed flags) and the load average at start and end are
  printed and written with the numbers. Run it on a quiet machine (load < 0.5) for the README.

Writes ``speed_quality.png`` (matplotlib if installed, else drawn with OpenCV), ``speed_quality.csv``
and ``speed_quality.json`` under --out.
"""
from __future__ import annotations

import argparse
import csv
import importlib.util
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from litematch_sdk.core.hardware import cpu_name, load_average, speed_flags
from litematch_sdk.data.synthetic import heldout_set
from litematch_sdk.evaluation.evaluate import evaluate
from litematch_sdk.evaluation.latency import QUIET_LOAD, parse_size

SGBM = "OpenCV SGBM"
FIELDS = ("dataset", "method", "model", "backend", "precision", "scale", "pairs", "size", "latency_ms", "epe",
          "bad2", "d1")


def _datasets(real_root: Path | None, pairs: int, size: tuple[int, int]) -> dict[str, Sequence[Any]]:
    sets: dict[str, Sequence[Any]] = {}
    if real_root is not None:
        from litematch_sdk.data.datasets import open_dataset

        real = open_dataset("middlebury", real_root)
        if len(real) == 0:
            raise SystemExit(f"no Middlebury scene under {real_root}; run litematch data middlebury "
                             f"--out {real_root} first")
        sets["real (Middlebury Motorcycle, quarter)"] = [real[i] for i in range(len(real))]
    sets[f"synthetic held-out ({pairs} pairs, {size[0]}x{size[1]})"] = heldout_set(pairs, *size)
    return sets


def _point(dataset: str, method: str, samples: Sequence[Any], predict: Callable[[np.ndarray, np.ndarray], Any],
           **facts: Any) -> dict[str, Any]:
    predict(samples[0].left, samples[0].right)                     # warm-up: compilation, caches
    report = evaluate(predict, samples, label=method)
    m = report.metrics("all")
    h, w = samples[0].disp.shape
    row = {"dataset": dataset, "method": method, "model": None, "backend": None, "precision": None, "scale": None,
           **facts, "pairs": len(samples), "size": f"{h}x{w}", "latency_ms": report.ms_per_pair, "epe": m["epe"],
           "bad2": m["bad2"], "d1": m["d1"]}
    print(f"  {dataset}: {method}: {row['latency_ms']:.0f} ms/pair, EPE {row['epe']:.3f} px, "
          f"Bad-2 {row['bad2']:.2f} %", flush=True)
    return row


def _methods(args: argparse.Namespace) -> list[tuple[str, Any, dict[str, Any]]]:
    """(label, predict function, facts) for the model at each scale, each extra model at scale 1."""
    from litematch_sdk.runtime.matcher import MatcherSpec
    from litematch_sdk.runtime.options import PredictOptions

    out = []
    wanted = [(args.model, args.backend, args.scales)] + [
        (e.split(":")[0], e.split(":")[1] if ":" in e else args.backend, [1.0]) for e in args.extra]
    for model, backend, scales in wanted:
        matcher = MatcherSpec(model, backend=backend, threads=args.threads, precision=args.precision,
                              random_init=args.random_weights).build()
        info = matcher.info
        for s in scales:
            options = PredictOptions(scale=s)
            label = f"{model} {info['backend']} {info.get('precision', '')} x{s:g}".replace("  ", " ")
            out.append((label, lambda left, right, m=matcher, o=options: m.predict(left, right, o),
                        {"model": model, "backend": info["backend"], "precision": info.get("precision"), "scale": s}))
    return out


def _sgbm(threads: int | None) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    import cv2

    from litematch_sdk.evaluation.baselines import sgbm_disparity

    if threads:
        cv2.setNumThreads(threads)
    return sgbm_disparity


# --------------------------------------------------------------------------- the chart

def _plot_matplotlib(rows: list[dict[str, Any]], datasets: list[str], title: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(datasets), figsize=(6 * len(datasets), 8), squeeze=False)
    for j, ds in enumerate(datasets):
        mine = [r for r in rows if r["dataset"] == ds]
        for i, (key, name) in enumerate((("epe", "EPE (px)"), ("bad2", "Bad-2 (%)"))):
            ax = axes[i][j]
            for model in dict.fromkeys(r["model"] for r in mine):
                pts = [r for r in mine if r["model"] == model]
                xs, ys = [r["latency_ms"] / 1000 for r in pts], [r[key] for r in pts]
                sgbm = model is None
                ax.plot(xs, ys, "*" if sgbm else "o-", ms=14 if sgbm else 7, label=SGBM if sgbm else pts[0]["method"]
                        .rsplit(" x", 1)[0])
                for r, x, y in zip(pts, xs, ys):
                    ax.annotate(SGBM if sgbm else f"x{r['scale']:g}", (x, y), textcoords="offset points",
                                xytext=(5, 5), fontsize=8)
            ax.set(xlabel="latency per pair (s)", ylabel=name)
            if i == 0:
                ax.set_title(ds, fontsize=10)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_opencv(rows: list[dict[str, Any]], datasets: list[str], title: str, path: Path) -> None:
    import cv2

    cw, ch, m = 560, 360, 60
    img = np.full((2 * ch + 40, len(datasets) * cw, 3), 255, np.uint8)
    cv2.putText(img, title[:150], (10, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    colours = [(180, 110, 30), (40, 140, 40), (30, 30, 200), (150, 60, 150), (20, 160, 200)]
    for j, ds in enumerate(datasets):
        mine = [r for r in rows if r["dataset"] == ds]
        models = list(dict.fromkeys(r["model"] for r in mine))
        for i, (key, name) in enumerate((("epe", "EPE (px)"), ("bad2", "Bad-2 (%)"))):
            x0, y0 = j * cw + m, 40 + i * ch + 20
            w, h = cw - m - 20, ch - m - 20
            xs = [r["latency_ms"] / 1000 for r in mine]
            ys = [r[key] for r in mine]
            xmax, ymax = max(xs) * 1.3, max(ys) * 1.15

            def at(x: float, y: float, x0: int = x0, y0: int = y0, w: int = w, h: int = h, xmax: float = xmax,
                   ymax: float = ymax) -> tuple[int, int]:
                return int(x0 + x / xmax * w), int(y0 + h - y / ymax * h)

            cv2.rectangle(img, (x0, y0), (x0 + w, y0 + h), (0, 0, 0), 1)
            for t in np.linspace(0, 1, 5):
                cv2.putText(img, f"{t * xmax:.2g}", at(t * xmax, 0)[0:1] + (y0 + h + 14,), cv2.FONT_HERSHEY_SIMPLEX,
                            0.35, (0, 0, 0), 1, cv2.LINE_AA)
                cv2.putText(img, f"{t * ymax:.2g}", (x0 - 40, at(0, t * ymax)[1] + 4), cv2.FONT_HERSHEY_SIMPLEX,
                            0.35, (0, 0, 0), 1, cv2.LINE_AA)
            cv2.putText(img, f"{name} vs latency per pair (s): {ds}"[:80], (x0, y0 - 6), cv2.FONT_HERSHEY_SIMPLEX,
                        0.4, (0, 0, 0), 1, cv2.LINE_AA)
            for k, model in enumerate(models):
                pts = [(at(r["latency_ms"] / 1000, r[key]), r) for r in mine if r["model"] == model]
                colour = (0, 0, 0) if model is None else colours[k % len(colours)]
                for (a, _), (b, _) in zip(pts, pts[1:]):
                    cv2.line(img, a, b, colour, 1, cv2.LINE_AA)
                for p, r in pts:
                    if model is None:
                        cv2.drawMarker(img, p, colour, cv2.MARKER_STAR, 14, 2)
                    else:
                        cv2.circle(img, p, 4, colour, -1, cv2.LINE_AA)
                    label = SGBM if model is None else f"{r['method'].rsplit(' x', 1)[0]} x{r['scale']:g}"
                    cv2.putText(img, label, (p[0] + 6, p[1] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.35, colour, 1,
                                cv2.LINE_AA)
    cv2.imwrite(str(path), img)


def plot(rows: list[dict[str, Any]], title: str, path: Path) -> str:
    datasets = list(dict.fromkeys(r["dataset"] for r in rows))
    if importlib.util.find_spec("matplotlib") is not None:
        _plot_matplotlib(rows, datasets, title, path)
        return "matplotlib"
    _plot_opencv(rows, datasets, title, path)
    return "opencv (matplotlib is not installed)"


# --------------------------------------------------------------------------- main

def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="base", help="manifest name or checkpoint, timed at each --scales")
    ap.add_argument("--scales", type=lambda s: [float(x) for x in s.split(",")], default=[1.0, 0.75, 0.5])
    ap.add_argument("--extra", action="append", default=[], metavar="MODEL[:BACKEND]",
                    help="another model at scale 1 (repeatable), e.g. ir or ir:torch")
    ap.add_argument("--backend", default="auto")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--precision", default="auto", help="auto (f32), or bf16 as the README's table was measured")
    ap.add_argument("--real-root", type=Path, default=None, help="the folder `litematch data middlebury` wrote")
    ap.add_argument("--synthetic-pairs", type=int, default=16)
    ap.add_argument("--synthetic-size", type=parse_size, default=(256, 512))
    ap.add_argument("--random-weights", action="store_true", help="untrained models (to test this script only)")
    ap.add_argument("--out", type=Path, default=Path("runs/speed-quality"))
    args = ap.parse_args(argv)

    start = load_average()
    machine = {"cpu": cpu_name(), "cpu_flags": speed_flags(), "threads": args.threads,
               "loadavg_start": None if start is None else list(start)}
    print(f"machine: {machine['cpu']} ({' '.join(machine['cpu_flags']) or 'no AVX2 / AVX-512 / AMX'}), "
          f"threads {args.threads or 'default'}; load average at start "
          f"{'unknown' if start is None else ', '.join(f'{v:.2f}' for v in start)}", flush=True)
    if start is None or start[0] > QUIET_LOAD:
        print(f"WARNING: the 1-minute load average is not below {QUIET_LOAD}: every latency here is slower than "
              "this machine's and the points move against each other; rerun on a quiet machine for the README",
              file=sys.stderr, flush=True)
    sets = _datasets(args.real_root, args.synthetic_pairs, args.synthetic_size)
    methods = _methods(args) + [(SGBM, _sgbm(args.threads), {})]
    rows = [_point(ds, label, samples, predict, **facts) for ds, samples in sets.items()
            for label, predict, facts in methods]
    end = load_average()
    machine["loadavg_end"] = None if end is None else list(end)
    print(f"load average at end {'unknown' if end is None else ', '.join(f'{v:.2f}' for v in end)}")

    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "speed_quality.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=FIELDS)
        writer.writeheader()
        writer.writerows(rows)
    (args.out / "speed_quality.json").write_text(json.dumps(
        {"machine": machine, "command": " ".join(sys.argv), "random_weights": args.random_weights, "rows": rows},
        indent=1) + "\n")
    load = "/".join("?" if v is None else f"{v[0]:.2f}" for v in (start, end))
    title = (f"{machine['cpu']}, threads {args.threads or 'default'}, load {load} (start/end)"
             + (", RANDOM WEIGHTS (script test only)" if args.random_weights else ""))
    how = plot(rows, title, args.out / "speed_quality.png")
    print(f"wrote {args.out}/speed_quality.png ({how}), speed_quality.csv, speed_quality.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
