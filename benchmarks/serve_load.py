"""Load test of `litematch serve`: N concurrent clients x M requests against a real server on 127.0.0.1.

    python benchmarks/serve_load.py --random-weights                      # 8 clients x 10, 128x256, base
    python benchmarks/serve_load.py --clients 16 --requests 20 --workers 2 --queue 4 --json load.json

Starts `litematch serve` on a free loopback port (never any other address), warms it up with one
request, then each client thread sends its M requests back to back (after a 503 it waits
min(Retry-After, --backoff) s). Reports requests/s, p50/p99 latency of the 200s and the 503s,
the 503 share, the server's peak RSS (VmHWM) and its RSS early vs late in the run, and checks
that no request was lost (each got 200 or 503) and that RSS did not grow (late median <= early
median x 1.10 + 32 MB). Exits 1 when a check fails. Bounded: past --deadline the clients send
nothing more (reported as skipped), and each request times out after 120 s.
"""
from __future__ import annotations

import argparse
import io
import json
import statistics
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np
from PIL import Image

from litematch_sdk.serve.spawn import served

RSS_GROWTH = (1.10, 32.0)   # allowed late/early RSS: factor and MB


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--clients", type=int, default=8)
    p.add_argument("--requests", type=int, default=10, help="requests per client")
    p.add_argument("--size", default="128x256", help="HxW of the synthetic pair")
    p.add_argument("--model", default="base")
    p.add_argument("--random-weights", action="store_true", help="serve an untrained model (latency only)")
    p.add_argument("--backend", default="torch")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--queue", type=int, default=4)
    p.add_argument("--threads", type=int, default=1, help="intra-op threads of the server's backend")
    p.add_argument("--backoff", type=float, default=0.1, help="longest wait after a 503, seconds")
    p.add_argument("--deadline", type=float, default=300.0, help="stop the clients after this many seconds")
    p.add_argument("--json", type=Path, default=None, help="also write the report here")
    return p.parse_args(argv)


def png_pair(size: str) -> tuple[bytes, bytes]:
    h, w = (int(v) for v in size.split("x"))
    left = np.random.default_rng(0).integers(0, 256, (h, w + 8, 3), dtype=np.uint8)
    out = []
    for img in (left[:, :w], left[:, 8:w + 8]):
        buf = io.BytesIO()
        Image.fromarray(np.ascontiguousarray(img)).save(buf, format="PNG")
        out.append(buf.getvalue())
    return out[0], out[1]


def rss_mb(pid: int, field: str = "VmRSS") -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"no {field} for pid {pid}")


def client(url: str, files: dict, n: int, backoff: float, deadline: float, out: list) -> None:
    with httpx.Client(timeout=120) as http:
        for _ in range(n):
            if time.monotonic() > deadline:
                out.append(("deadline", 0.0))
                continue
            t0 = time.perf_counter()
            try:
                r = http.post(f"{url}/v1/disparity", files=files, data={"output": "npy"})
                status: int | str = r.status_code
            except httpx.HTTPError as e:
                status = type(e).__name__
            out.append((status, time.perf_counter() - t0))
            if status == 503:
                time.sleep(min(float(r.headers.get("retry-after", 1)), backoff))


def percentile(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def run(args: argparse.Namespace) -> dict:
    serve_args = ["--model", args.model, "--backend", args.backend, "--workers", str(args.workers),
                  "--queue", str(args.queue), "--log-level", "warning"] + (["--random-weights"] * args.random_weights)
    with served(serve_args, threads=args.threads) as (proc, url):
        left, right = png_pair(args.size)
        files = {"left": ("l.png", left, "image/png"), "right": ("r.png", right, "image/png")}
        assert httpx.post(f"{url}/v1/disparity", files=files, timeout=120).status_code == 200, "warm-up failed"
        samples: list[tuple[float, float]] = []
        stop = threading.Event()

        def sample() -> None:
            while not stop.wait(0.1):
                samples.append((time.monotonic(), rss_mb(proc.pid)))

        sampler = threading.Thread(target=sample, daemon=True)
        results: list[list] = [[] for _ in range(args.clients)]
        deadline = time.monotonic() + args.deadline
        threads = [threading.Thread(target=client, args=(url, files, args.requests, args.backoff, deadline, out))
                   for out in results]
        t0 = time.monotonic()
        sampler.start()
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        wall = time.monotonic() - t0
        stop.set()
        sampler.join()
        peak = rss_mb(proc.pid, "VmHWM")
        metrics = httpx.get(f"{url}/metrics", timeout=10).text
    flat = [r for out in results for r in out]
    by_status: dict[str, int] = {}
    for status, _ in flat:
        by_status[str(status)] = by_status.get(str(status), 0) + 1
    ok = [dt for s, dt in flat if s == 200]
    shed = [dt for s, dt in flat if s == 503]
    fifth = max(1, len(samples) // 5)
    early = statistics.median(v for _, v in samples[:fifth]) if samples else float("nan")
    late = statistics.median(v for _, v in samples[-fifth:]) if samples else float("nan")
    skipped = by_status.get("deadline", 0)
    lost = args.clients * args.requests - len(ok) - len(shed) - skipped
    served_metric = sum(float(line.rsplit(" ", 1)[1]) for line in metrics.splitlines()
                        if line.startswith('litematch_requests_total{route="/v1/disparity",status="200"}'))
    return {
        "clients": args.clients, "requests_per_client": args.requests, "size": args.size, "model": args.model,
        "random_weights": args.random_weights, "workers": args.workers, "queue": args.queue,
        "wall_s": round(wall, 2), "by_status": by_status,
        "requests_per_s": round(len(flat) / wall, 2), "ok_per_s": round(len(ok) / wall, 2),
        "share_503": round(len(shed) / max(len(flat), 1), 3),
        "p50_ms_200": percentile(ok, 50) and round(percentile(ok, 50) * 1e3, 1),
        "p99_ms_200": percentile(ok, 99) and round(percentile(ok, 99) * 1e3, 1),
        "p50_ms_503": percentile(shed, 50) and round(percentile(shed, 50) * 1e3, 1),
        "p99_ms_503": percentile(shed, 99) and round(percentile(shed, 99) * 1e3, 1),
        "peak_rss_mb": round(peak, 1), "rss_early_mb": round(early, 1), "rss_late_mb": round(late, 1),
        "lost": lost, "skipped_at_deadline": skipped, "server_counted_200": served_metric,
        "client_counted_200": len(ok) + 1,   # + warm-up
        "rss_grew": bool(late > early * RSS_GROWTH[0] + RSS_GROWTH[1]),
    }


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    report = run(args)
    text = json.dumps(report, indent=2)
    print(text)
    if args.json is not None:
        args.json.write_text(text + "\n")
    failed = [what for what, bad in (("requests lost (neither 200 nor 503)", report["lost"] > 0),
                                     ("server RSS grew over the run", report["rss_grew"]),
                                     ("server and client disagree on the 200 count",
                                      report["server_counted_200"] != report["client_counted_200"])) if bad]
    for what in failed:
        print(f"FAILED: {what}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
