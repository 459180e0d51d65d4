"""int8 for the base model: post-training calibration (PTQ), then quantisation-aware fine-tuning
(QAT) by distillation from the fp32 model, exported to a QDQ ONNX graph (issue 27 item 2).

The fake quantisation is `litematch_sdk.training.qat` (torch's fake-quantize ops; convolutions
only, the cost volume, arg-max read-out, attention softmax, FFT high-pass and convex upsampling
stay float). Calibration and fine-tuning use ONLY procedural pairs (`render_pair`, seeds below
the held-out range; photograph textures from `--textures` as in training); the held-out
synthetic set and the real Middlebury pair are for evaluation only.

Judged by the accuracy contract (`litematch_sdk.core.precision.CONTRACT`, `precision_contract.py`)
against the fp32 torch model, full size through `StereoMatcher`, on the held-out synthetic pairs
and on the real pair.

    litematch data middlebury --out runs/middlebury-real
    python benchmarks/qat_int8.py --scope no-cost --qat-minutes 25 --out runs/qat --export --speed

Steps: PTQ row (calibrated fake-quant in torch), QAT row (after `--qat-minutes` of fine-tuning on
1 thread), then with `--export` the QDQ graph run by onnxruntime and OpenVINO (f32 inference
precision, so only the int8 convolutions differ) against the torch fake-quant model and fp32,
and with `--speed` each int8 graph against the fp32 graph on the same runtime at `--size`.
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import time
from pathlib import Path
from typing import Any

import torch
from precision_contract import compare_sets, disparities
from qat_graphs import run_graphs

from litematch_sdk.backends.torch_backend import TorchBackend
from litematch_sdk.core.precision import CONTRACT
from litematch_sdk.data.datasets import open_dataset
from litematch_sdk.data.synthetic import HELDOUT_SEED_BASE, heldout_set, render_pair
from litematch_sdk.data.textures import TexturePool
from litematch_sdk.evaluation.latency import parse_size
from litematch_sdk.runtime.matcher import StereoMatcher
from litematch_sdk.training import qat
from litematch_sdk.training.batches import synthetic_batches, to_tensors
from litematch_sdk.weights.load import load_model

ROOT = Path(__file__).resolve().parents[1]
CALIB_SEED0 = 1_000_000          # training seeds (below HELDOUT_SEED_BASE), as benchmarks/int8_quantisation.py
TRAIN_SEED = 3                   # synthetic_batches: pair k is 3 * 1_000_003 + k, below the held-out range


def calibration_pairs(n: int, size: tuple[int, int]) -> list[tuple[torch.Tensor, torch.Tensor]]:
    assert CALIB_SEED0 + n < HELDOUT_SEED_BASE
    out = []
    for seed in range(CALIB_SEED0, CALIB_SEED0 + n):
        left, right, _, _ = to_tensors([render_pair(seed, *size)], "cpu")
        out.append((left, right))
    return out


def eval_sets(real: Path, heldout: int) -> dict[str, list[Any]]:
    return {f"synthetic held-out ({heldout} x 256x512)": heldout_set(heldout),
            "real pair (Middlebury)": list(open_dataset("middlebury", real))}


def meets(rows: dict[str, dict[str, Any]]) -> bool:
    return all(r["within"] for r in rows.values())


def distill_loss(student: dict, teacher: dict) -> tuple[torch.Tensor, dict[str, float]]:
    """L1 on the full-resolution disparity and on D'2 (in full-resolution pixels), plus 10 x the KL of
    Softmax_d of C0 and C2 (the distributions whose arg-max the read-out takes) to the fp32 model's."""
    def kl(c_s: torch.Tensor, c_t: torch.Tensor) -> torch.Tensor:
        p_t = c_t.softmax(1)
        return (p_t * (c_t.log_softmax(1) - c_s.log_softmax(1))).sum(1).mean()

    terms = {"l1_full": (student["D_base"] - teacher["D_base"]).abs().mean(),
             "l1_quarter": 4 * (student["D2_refined"] - teacher["D2_refined"]).abs().mean(),
             "kl_c2": 10 * kl(student["C2"], teacher["C2"]), "kl_c0": 10 * kl(student["C0"], teacher["C0"])}
    return sum(terms.values()), {k: float(v.detach()) for k, v in terms.items()}


def fine_tune(student, teacher, minutes: float, lr: float, batch: int, crop: tuple[int, int],
              textures: Path | None, log_every: int = 20) -> dict[str, Any]:
    pool = TexturePool.from_dir(textures) if textures and textures.is_dir() else None
    opt = torch.optim.Adam(student.parameters(), lr=lr)
    batches = synthetic_batches(batch, crop, TRAIN_SEED, 0, pool)
    student.train()
    t0, step, history = time.perf_counter(), 0, []
    while time.perf_counter() - t0 < minutes * 60:
        left, right, _, _ = to_tensors(next(batches), "cpu")
        with torch.no_grad():
            target = teacher(left, right, intermediates=True)
        loss, terms = distill_loss(student(left, right, intermediates=True), target)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        if step % log_every == 0 or step == 1:
            history.append({"step": step, "s": round(time.perf_counter() - t0), **terms})
            print(f"step {step} {time.perf_counter() - t0:.0f}s " + " ".join(f"{k} {v:.4f}" for k, v in terms.items()),
                  flush=True)
    student.eval()
    return {"steps": step, "seconds": time.perf_counter() - t0, "lr": lr, "batch": batch,
            "crop": f"{crop[0]}x{crop[1]}", "history": history}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="base")
    ap.add_argument("--scope", default="no-cost", choices=qat.SCOPES)
    ap.add_argument("--real", type=Path, default=ROOT / "runs/middlebury-real")
    ap.add_argument("--heldout", type=int, default=4, help="held-out synthetic pairs (256x512)")
    ap.add_argument("--calib", type=int, default=12)
    ap.add_argument("--calib-size", type=parse_size, default=(256, 512))
    ap.add_argument("--qat-minutes", type=float, default=25.0, help="0: PTQ only")
    ap.add_argument("--lr", type=float, default=2e-5)
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--crop", type=parse_size, default=(128, 256))
    ap.add_argument("--textures", type=Path, default=ROOT / "runs/textures")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=ROOT / "runs/qat")
    ap.add_argument("--resume", type=Path, default=None, help="a fine-tuned state (out/qat_state.pt): skip QAT")
    ap.add_argument("--export", action="store_true", help="export the QDQ graph and run it on both runtimes")
    ap.add_argument("--speed", action="store_true")
    ap.add_argument("--size", type=parse_size, default=(384, 1248))
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    report: dict[str, Any] = {"model": args.model, "scope": args.scope, "threads": args.threads,
                              "loadavg_start": os.getloadavg()[0], "contract": CONTRACT}

    def save() -> None:
        (args.out / "report.json").write_text(json.dumps(report, indent=1) + "\n")

    teacher, info = load_model(args.model)
    sets = eval_sets(args.real, args.heldout)
    facts = {"model": args.model}
    ref = disparities(StereoMatcher.from_backend(TorchBackend(teacher, threads=args.threads), **facts), sets)
    student = copy.deepcopy(teacher)
    report["quantised_convs"] = len(qat.prepare(student, args.scope))
    if args.resume is not None:                 # a fine-tuned state: its calibrated ranges come with it
        student.load_state_dict(torch.load(args.resume, map_location="cpu"))
        qat.set_mode(student, "quant")
        report["resumed"] = str(args.resume)
    else:
        t0 = time.perf_counter()
        qat.calibrate(student, calibration_pairs(args.calib, args.calib_size))
        report["calibration"] = {"pairs": args.calib, "size": "x".join(map(str, args.calib_size)),
                                 "seeds": [CALIB_SEED0, CALIB_SEED0 + args.calib - 1],
                                 "seconds": time.perf_counter() - t0}
        matcher = StereoMatcher.from_backend(TorchBackend(student, threads=args.threads), **facts)
        report["ptq"] = compare_sets(ref, disparities(matcher, sets), sets)
        print("PTQ", json.dumps(report["ptq"], indent=1), flush=True)
        save()
        if args.qat_minutes > 0:
            report["qat_training"] = fine_tune(student, teacher, args.qat_minutes, args.lr, args.batch, args.crop,
                                               args.textures)
            torch.save(student.state_dict(), args.out / "qat_state.pt")
    if args.resume is not None or args.qat_minutes > 0:
        matcher = StereoMatcher.from_backend(TorchBackend(student, threads=args.threads), **facts)
        report["qat"] = compare_sets(ref, disparities(matcher, sets), sets)
        print("QAT", json.dumps(report["qat"], indent=1), flush=True)
        save()
    if args.export:
        report["graphs"] = run_graphs(teacher, student, info, sets, ref, args)
    report["loadavg_end"] = os.getloadavg()[0]
    report["meets_contract"] = {k: meets(v) for k, v in report.items() if k in ("ptq", "qat")}
    save()
    print(json.dumps({k: report[k] for k in ("meets_contract", "loadavg_start", "loadavg_end")}))


if __name__ == "__main__":
    main()
