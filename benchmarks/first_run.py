"""The two first-run ratios: a fresh process's first prediction, and a fresh server's first request
(targets: at most 2x and 1.5x a steady one).

    python benchmarks/first_run.py                                   # both, base and ir, openvino and onnxruntime
    python benchmarks/first_run.py --part predict --variant ir --backend openvino --runs 5
    python benchmarks/first_run.py --part serve --variant base --size 384x1248

Targets: the first ``--variant ir`` prediction of a fresh light install <= 2x a steady one, and the first
``litematch serve`` request <= 1.5x a steady one. Every measurement runs in a new process with a new,
empty ``LITEMATCH_HOME`` (no exported graph, no compiled OpenVINO blobs), as on a fresh install; the
predict part hides torch from that process (``sys.modules["torch"] = None``), as the light install has
none, so the model is the graph shipped in ``weights_manifest/files``. "first" is the first
``predict`` after the matcher is built (the build, OpenVINO's compile included, is printed apart);
"steady" the median of the next ``--runs``; the pair is one rendered synthetic pair of ``--size``. Each
row is the median of ``--repeat`` fresh processes (all their ratios are printed).
The serve part starts ``litematch serve --model VARIANT`` and times POST /v1/disparity from the
client after /readyz answers 200. Loaded machines move every number: read the ratios.
"""
from __future__ import annotations

import argparse
import io
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

TARGETS = {"predict": 2.0, "serve": 1.5}

CHILD = r"""
import json, sys, time
sys.modules["torch"] = None                      # the light install has no torch
import numpy as np
from litematch_sdk import StereoMatcher
from litematch_sdk.data.synthetic import render_pair
variant, backend, precision = sys.argv[1:4]
threads, runs, h, w = map(int, sys.argv[4:8])
s = render_pair(0, h, w)
t = time.perf_counter()
m = StereoMatcher(variant, backend=backend, threads=threads, precision=precision)
build = time.perf_counter() - t
times = []
for _ in range(runs + 1):
    t = time.perf_counter()
    m.predict(s.left, s.right)
    times.append(time.perf_counter() - t)
print(json.dumps({"build_s": build, "times_s": times, "backend": m.info["backend"], "precision": m.info["precision"]}))
"""


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--part", choices=("predict", "serve", "both"), default="both")
    p.add_argument("--variant", choices=("base", "ir", "both"), default="both")
    p.add_argument("--backend", choices=("openvino", "onnxruntime", "both"), default="both")
    p.add_argument("--size", default="384x1248", help="HxW of the synthetic pair")
    p.add_argument("--runs", type=int, default=4, help="steady runs after the first")
    p.add_argument("--repeat", type=int, default=3, help="fresh processes per row; the row gives their median ratio")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--precision", default="auto", help="what the matcher / server is given (auto is f32)")
    return p.parse_args(argv)


def each(value: str, every: tuple[str, ...]) -> tuple[str, ...]:
    return every if value == "both" else (value,)


def fresh_env(home: str, threads: int) -> dict[str, str]:
    return {**os.environ, "LITEMATCH_HOME": home, "OMP_NUM_THREADS": str(threads)}


def predict_ratio(variant: str, backend: str, size: tuple[int, int], runs: int, threads: int, precision: str) -> dict:
    with tempfile.TemporaryDirectory(prefix="litematch-fresh-") as home:
        cmd = [sys.executable, "-c", CHILD, variant, backend, precision, str(threads), str(runs), *map(str, size)]
        out = subprocess.run(cmd, env=fresh_env(home, threads), capture_output=True, text=True, check=True)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    first, steady = got["times_s"][0], statistics.median(got["times_s"][1:])
    return {"part": "predict", "variant": variant, "backend": got["backend"], "precision": got["precision"],
            "build_s": round(got["build_s"], 2), "first_s": round(first, 3), "steady_s": round(steady, 3),
            "ratio": round(first / steady, 2), "with_build_ratio": round((got["build_s"] + first) / steady, 2)}


def png_pair(size: tuple[int, int]) -> dict:
    from PIL import Image

    from litematch_sdk.data.synthetic import render_pair

    s = render_pair(0, *size)
    files = {}
    for name, img in (("left", s.left), ("right", s.right)):
        buf = io.BytesIO()
        Image.fromarray(np.ascontiguousarray(img)).save(buf, format="PNG")
        files[name] = (f"{name}.png", buf.getvalue(), "image/png")
    return files


def serve_ratio(variant: str, backend: str, size: tuple[int, int], runs: int, threads: int, precision: str) -> dict:
    import httpx

    from litematch_sdk.serve.spawn import served

    files = png_pair(size)
    saved = os.environ.copy()
    with tempfile.TemporaryDirectory(prefix="litematch-fresh-") as home:
        os.environ.update(fresh_env(home, threads))
        try:
            args = ["--model", variant, "--backend", backend, "--precision", precision, "--log-level", "warning"]
            with served(args, threads=threads, ready_timeout_s=600) as (_, url), httpx.Client(timeout=300) as http:
                times = []
                for _ in range(runs + 1):
                    t = time.perf_counter()
                    r = http.post(f"{url}/v1/disparity", files=files, data={"output": "npy"})
                    times.append(time.perf_counter() - t)
                    r.raise_for_status()
        finally:
            os.environ.clear()
            os.environ.update(saved)
    first, steady = times[0], statistics.median(times[1:])
    return {"part": "serve", "variant": variant, "backend": backend, "precision": precision, "first_s": round(first, 3),
            "steady_s": round(steady, 3), "ratio": round(first / steady, 2)}


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    size = tuple(int(v) for v in args.size.lower().split("x"))
    print("command:", " ".join([Path(sys.executable).name, *sys.argv]), "| load", os.getloadavg())
    rows = []
    for part in each(args.part, ("predict", "serve")):
        measure = predict_ratio if part == "predict" else serve_ratio
        for variant in each(args.variant, ("base", "ir")):
            for backend in each(args.backend, ("openvino", "onnxruntime")):
                tries = [measure(variant, backend, size, args.runs, args.threads, args.precision)
                         for _ in range(args.repeat)]
                row = sorted(tries, key=lambda r: r["ratio"])[len(tries) // 2]        # the median try
                row["ratios"] = [r["ratio"] for r in tries]
                row["target"] = TARGETS[part]
                row["met"] = row["ratio"] <= TARGETS[part]
                rows.append(row)
                print(json.dumps(row), flush=True)
    print("load at the end", os.getloadavg())
    return 0 if all(r["met"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
