"""Is the IR head's gate selective? Gate against base's |error| on the held-out synthetic set
(the paper's IR head "selectively refines uncertain regions").

For each held-out pair, the IR model's gate g_t (1/4 resolution, bilinearly upsampled) is compared
with the |error| of the base disparity D_base of the SAME model (its non-iterative output, which
the IR head starts from), over valid pixels: Spearman's rank correlation per pair (median) and
pooled over all pairs, for g_1 (the gate that sees D'2), the mean over iterations, and g_n. The
issue's bar: Spearman(g, |error|) >= 0.3. A figure shows, per row, the left image, base's |error|
and g_1 side by side (same colour map; the error scaled to its 99th percentile, the gate to 0..1).

    python experiments/ir_gate.py --model runs/ir/last.pt --pairs 16 --size 256x512 --out docs/ir_gate.png
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from litematch_sdk.data.synthetic import heldout_set
from litematch_sdk.evaluation.latency import parse_size
from litematch_sdk.weights import load_model


def ranks(x: np.ndarray) -> np.ndarray:
    """Average ranks (ties share the mean of their positions), 0-based."""
    order = np.argsort(x, kind="stable")
    r = np.empty(len(x), dtype=np.float64)
    r[order] = np.arange(len(x), dtype=np.float64)
    _, inverse, counts = np.unique(x, return_inverse=True, return_counts=True)
    if (counts > 1).any():                                  # mean rank per tied value
        sums = np.bincount(inverse, weights=r)
        r = (sums / counts)[inverse]
    return r


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rho: Pearson's correlation of the ranks."""
    ra, rb = ranks(a) - (len(a) - 1) / 2, ranks(b) - (len(b) - 1) / 2
    return float((ra * rb).sum() / np.sqrt((ra * ra).sum() * (rb * rb).sum()))


def colour(x: np.ndarray, top: float) -> np.ndarray:
    u8 = np.clip(x / max(top, 1e-6) * 255, 0, 255).astype(np.uint8)
    return cv2.applyColorMap(u8, cv2.COLORMAP_INFERNO)


def label(img: np.ndarray, text: str) -> np.ndarray:
    img = img.copy()
    cv2.putText(img, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return img


@torch.no_grad()
def measure(model: torch.nn.Module, pairs: list, iters: int | None) -> tuple[dict, list[dict], list[dict]]:
    """Per-pair and pooled Spearman of gates against base's |error|; the maps of each pair."""
    rows, maps, pooled = [], [], {"g1": [], "gmean": [], "glast": [], "err": []}
    for s in pairs:
        left, right = (torch.from_numpy(a).permute(2, 0, 1)[None].float() for a in (s.left, s.right))
        out = model(left, right, iters=iters, intermediates=True)
        full = [F.interpolate(g, size=left.shape[-2:], mode="bilinear", align_corners=False)[0, 0].numpy()
                for g in out["G_iters"]]
        gates = {"g1": full[0], "gmean": np.mean(full, axis=0), "glast": full[-1]}
        err = np.abs(out["D_base"][0, 0].numpy() - s.disp)
        v = s.valid
        rows.append({"pair": s.name, "base_epe": float(err[v].mean()),
                     **{k: spearman(g[v], err[v]) for k, g in gates.items()},
                     "g1_mean": float(gates["g1"][v].mean())})
        for k, g in gates.items():
            pooled[k].append(g[v])
        pooled["err"].append(err[v])
        maps.append({"left": s.left, "err": np.where(v, err, 0), "g1": gates["g1"]})
    err = np.concatenate(pooled["err"])
    pick = np.random.default_rng(0).permutation(len(err))[:2_000_000]
    summary = {f"spearman_{k}_pooled": spearman(np.concatenate(pooled[k])[pick], err[pick])
               for k in ("g1", "gmean", "glast")}
    summary.update({f"spearman_{k}_median": float(np.median([r[k] for r in rows])) for k in ("g1", "gmean", "glast")})
    return summary, rows, maps


def figure(maps: list[dict], path: Path, n: int) -> None:
    """Rows of (left image, base |error|, g_1) for the first `n` pairs."""
    lines = []
    for m in maps[:n]:
        left = cv2.cvtColor(m["left"], cv2.COLOR_RGB2BGR)
        err = colour(m["err"], float(np.percentile(m["err"], 99)))
        gate = colour(m["g1"], 1.0)                              # the gate on its own 0..1 scale
        lines.append(np.hstack([label(left, "left"), label(err, "base |error|"), label(gate, "gate g_1")]))
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.vstack(lines))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True, help="IR checkpoint path or manifest name")
    ap.add_argument("--pairs", type=int, default=16)
    ap.add_argument("--size", type=parse_size, default=(256, 512))
    ap.add_argument("--iters", type=int, default=None, help="IR iterations (default: the model's)")
    ap.add_argument("--out", type=Path, default=Path("docs/ir_gate.png"))
    ap.add_argument("--rows", type=int, default=3, help="pairs shown in the figure")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    model, info = load_model(args.model, variant="ir")
    summary, rows, maps = measure(model, heldout_set(args.pairs, *args.size), args.iters)
    figure(maps, args.out, args.rows)
    print(json.dumps({"model": info.name, "sha256": info.sha256, "ir_head": model.cfg.ir_head,
                      "iters": args.iters or model.cfg.ir_iters, "size": "x".join(map(str, args.size)),
                      "pairs": args.pairs, **summary,
                      "selective (pooled g1 >= 0.3)": summary["spearman_g1_pooled"] >= 0.3,
                      "figure": str(args.out), "per_pair": rows}, indent=1))


if __name__ == "__main__":
    main()
