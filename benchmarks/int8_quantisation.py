"""int8 post-training quantisation of the base graph with NNCF: accuracy and speed against fp32.

The exported graph (default: the shipped base graph, `litematch-base-synth-v5.onnx`; the figures
in export/README.md were measured on v1's) is read by OpenVINO and
quantised by `nncf.quantize` (8-bit weights and activations, the rest of the graph left to the
CPU's inference precision), calibrated ONLY on procedural pairs `render_pair(seed)` with training
seeds (never the bundled sample, seed 20,000,000, nor the held-out set, nor the real pair).

"Float" below is OpenVINO's fastest float precision (`fastest_precision`): bf16 where the CPU has
native bf16 (AMX / AVX512-BF16; opt-in, `auto` is f32), else f32; the int8 graph runs its
non-quantised ops in that precision too.

Accuracy (full size, through `StereoMatcher`'s padding and cropping): the bundled sample pair
(examples/data, 320x640) and the real Middlebury pair (`benchmarks/real_pair_middlebury.py`,
741x500). For OpenVINO float and each int8 scope (`--scopes`, see SCOPES): mean and max
|d - d_fp32| against onnxruntime fp32, and Bad-2 against the ground truth with its change.
The contract for shipping int8: mean |delta d| <= 0.1 px and Bad-2 within 0.5 points on both.

Speed: onnxruntime fp32, OpenVINO float and every int8 graph at `--size`, one warm-up each, then
`--rounds` rounds that run each backend once in turn (ratios comparable under a changing load).

    pip install nncf                                 # 3.4 with openvino 2026.5 here
    python benchmarks/real_pair_middlebury.py --out runs/middlebury-real
    python benchmarks/int8_quantisation.py --threads 1 --json int8.json   # all three scopes
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from litematch_sdk.backends.openvino_backend import DEVICE, OpenVinoBackend, fastest_precision
from litematch_sdk.backends.ort_backend import OrtBackend
from litematch_sdk.data.datasets import open_dataset
from litematch_sdk.data.sample import StereoSample
from litematch_sdk.data.synthetic import HELDOUT_SEED_BASE, render_pair
from litematch_sdk.evaluation.latency import parse_size
from litematch_sdk.evaluation.metrics import error_counts
from litematch_sdk.io import load_image, read_disparity
from litematch_sdk.runtime.matcher import StereoMatcher

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "weights_manifest/files/litematch-base-synth-v5.onnx"
SAMPLE = ROOT / "examples/data"
#: Calibration seeds: training seeds, far from the sample's 20,000,000 and the held-out set's.
CALIB_SEED0 = 1_000_000
CONTRACT = {"mean_abs_delta_px": 0.1, "bad2_change_points": 0.5}


def calibration_pairs(n: int, size: tuple[int, int]) -> list[dict[str, np.ndarray]]:
    """`n` procedural pairs at `size` as graph feeds (1,3,H,W float32 RGB 0..255)."""
    assert CALIB_SEED0 + n < HELDOUT_SEED_BASE
    feeds = []
    for seed in range(CALIB_SEED0, CALIB_SEED0 + n):
        s = render_pair(seed, *size)
        feeds.append({k: np.ascontiguousarray(a.transpose(2, 0, 1)[None], dtype=np.float32)
                      for k, a in (("left", s.left), ("right", s.right))})
    return feeds


#: Where int8 goes. "all": NNCF's default over the whole graph; "no-matmul": the same, but the
#: MatMuls (attention and correlation products) stay float; "encoders": only the convolutions of
#: the two feature encoders (`model.e1.*`, `model.e2.*`); from the cost volume on, all is float.
SCOPES = ("all", "no-matmul", "encoders")
ENCODERS = ("model.e1.", "model.e2.")


def _float_ops(graph: Path, model: Any, scope: str) -> list[str]:
    """OpenVINO op names that `scope` keeps in float (none for "all")."""
    import onnx

    if scope == "all":
        return []
    ops = list(model.get_ordered_ops())
    if scope == "no-matmul":
        return [o.get_friendly_name() for o in ops if o.get_type_name() == "MatMul"]
    weight = {n.name: n.input[1] for n in onnx.load(str(graph)).graph.node if n.op_type == "Conv"}
    keep = {f"{name}/WithoutBiases" for name, w in weight.items() if w.startswith(ENCODERS)}
    return [o.get_friendly_name() for o in ops if o.get_friendly_name() not in keep]


def quantise(graph: Path, out: Path, feeds: list[dict[str, np.ndarray]], scope: str) -> tuple[Path, float]:
    """NNCF int8 quantisation of `graph` in `scope` (see SCOPES), saved as OpenVINO IR at `out`;
    (path, seconds)."""
    import nncf
    import openvino as ov

    model = ov.Core().read_model(str(graph))
    t0 = time.perf_counter()
    ignored = nncf.IgnoredScope(names=_float_ops(graph, model, scope), validate=False)
    quantised = nncf.quantize(model, nncf.Dataset(feeds), subset_size=len(feeds),
                              preset=nncf.QuantizationPreset.MIXED, ignored_scope=ignored)
    seconds = time.perf_counter() - t0
    ov.save_model(quantised, str(out))
    return out, seconds


class CompiledIR:
    """A quantised OpenVINO IR behind the `Backend` protocol (this experiment only)."""

    pad_multiple, min_side, fixed_size = 32, 32, None

    def __init__(self, path: Path, precision: str, threads: int):
        import openvino as ov

        config = {"INFERENCE_PRECISION_HINT": precision, "PERFORMANCE_HINT": "LATENCY",
                  "INFERENCE_NUM_THREADS": threads}
        self.compiled = ov.Core().compile_model(str(path), DEVICE, config)
        self.request = self.compiled.create_infer_request()
        self.precision = f"int8+{precision}"

    def run(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        result = self.request.infer({"left": left, "right": right})
        return tuple(np.array(result[o], dtype=np.float32) for o in self.compiled.outputs)

    def describe(self) -> dict[str, Any]:
        return {"backend": "openvino", "device": "cpu", "precision": self.precision}


def eval_pairs(real_root: Path) -> list[StereoSample]:
    disp, valid = read_disparity(SAMPLE / "disp_gt.pfm")
    sample = StereoSample(left=load_image(SAMPLE / "left.png"), right=load_image(SAMPLE / "right.png"),
                          disp=disp, valid=valid, noc=None, name="bundled sample 320x640")
    return [sample, *open_dataset("middlebury", real_root)]


def accuracy(backends: dict[str, Any], pairs: list[StereoSample], ref: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for s in pairs:
        disp = {name: StereoMatcher.from_backend(b, model=name).predict(s.left, s.right).disparity
                for name, b in backends.items()}
        metrics = {name: error_counts(d, s.disp, s.valid).metrics() for name, d in disp.items()}
        rows = {}
        for name, d in disp.items():
            delta = np.abs(d - disp[ref])
            bad2 = metrics[name]["bad2"]
            rows[name] = {"mean_abs_delta_px": float(delta.mean()), "max_abs_delta_px": float(delta.max()),
                          "bad2": bad2, "bad2_change_points": bad2 - metrics[ref]["bad2"], "epe": metrics[name]["epe"]}
        out[s.name] = rows
    return out


def interleaved_times(backends: dict[str, Any], size: tuple[int, int], rounds: int
                      ) -> tuple[dict[str, list[float]], dict[str, float]]:
    """Seconds per run of each backend on one procedural pair, one warm-up each, then `rounds` rounds
    interleaved (so a load change hits every backend alike): (times, medians)."""
    pair = render_pair(0, *size)
    left, right = (np.ascontiguousarray(a.transpose(2, 0, 1)[None], dtype=np.float32) for a in (pair.left, pair.right))
    times: dict[str, list[float]] = {name: [] for name in backends}
    for b in backends.values():
        b.run(left, right)                                  # warm-up
    for _ in range(rounds):
        for name, b in backends.items():
            t0 = time.perf_counter()
            b.run(left, right)
            times[name].append(time.perf_counter() - t0)
    return times, {name: float(np.median(ts)) for name, ts in times.items()}


def speed(backends: dict[str, Any], size: tuple[int, int], rounds: int, float_ov: str) -> dict[str, Any]:
    times, med = interleaved_times(backends, size, rounds)
    return {"size": f"{size[0]}x{size[1]}", "rounds": rounds, "times_s": times, "median_s": med,
            "speed_vs_onnxruntime_f32": {n: med["onnxruntime f32"] / m for n, m in med.items()},
            f"speed_vs_{float_ov.replace(' ', '_')}": {n: med[float_ov] / m for n, m in med.items()}}


def verdict(acc: dict[str, Any], name: str) -> dict[str, Any]:
    worst = {k: max(abs(rows[name][k]) for rows in acc.values()) for k in CONTRACT}
    return {"worst": worst, "meets_contract": all(worst[k] <= CONTRACT[k] for k in CONTRACT)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--graph", type=Path, default=SHIPPED)
    ap.add_argument("--real", type=Path, default=ROOT / "runs/middlebury-real", help="the real pair's root")
    ap.add_argument("--calib", type=int, default=12, help="calibration pairs")
    ap.add_argument("--calib-size", type=parse_size, default=(256, 512))
    ap.add_argument("--scopes", default=",".join(SCOPES), help=f"comma-separated, of {', '.join(SCOPES)}")
    ap.add_argument("--size", type=parse_size, default=(384, 1248), help="speed size")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--skip-speed", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    import openvino as ov

    t = args.threads
    scopes = args.scopes.split(",")
    if not set(scopes) <= set(SCOPES):
        ap.error(f"--scopes: choose from {', '.join(SCOPES)}")
    work = Path(tempfile.mkdtemp(prefix="litematch-int8-"))
    feeds = calibration_pairs(args.calib, args.calib_size)
    out: dict[str, Any] = {"graph": str(args.graph), "calibration": {
        "pairs": args.calib, "size": "x".join(map(str, args.calib_size)),
        "seeds": [CALIB_SEED0, CALIB_SEED0 + args.calib - 1], "seconds": {}}, "threads": t,
        "loadavg_start": os.getloadavg()[0]}
    ref, fast = "onnxruntime f32", fastest_precision(ov.Core())     # bf16 where native, else f32
    backends = {ref: OrtBackend(args.graph, "cpu", t), f"openvino {fast}": OpenVinoBackend(args.graph, fast, t, None)}
    for scope in scopes:
        ir, out["calibration"]["seconds"][scope] = quantise(args.graph, work / f"int8-{scope}.xml", feeds, scope)
        backends[f"openvino int8[{scope}]+{fast}"] = CompiledIR(ir, fast, t)
    out["accuracy"] = accuracy(backends, eval_pairs(args.real), ref)
    out["contract"] = {name: verdict(out["accuracy"], name) for name in backends if name != ref}
    print(json.dumps(out, indent=1), flush=True)
    if not args.skip_speed:
        out["speed"] = speed(backends, args.size, args.rounds, f"openvino {fast}")
        out["loadavg_end"] = os.getloadavg()[0]
        print(json.dumps(out["speed"], indent=1))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
