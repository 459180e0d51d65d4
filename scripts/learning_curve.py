"""The starters' learning curve: validation EPE/D1 against steps and CPU-hours, and the real pair.

    python scripts/learning_curve.py --run "base stage 1=runs/s1/log.txt" \\
        --run "base stage 2=runs/base/log.txt" --run "ir stage 2=runs/ir/log.txt" \\
        --real "base stage 2=runs/base/real" --real "ir stage 2=runs/ir/real" --out docs/training/learning_curve

Reads each run's trainer log (`litematch train ... 2> log.txt`: the "step N ... HH:MM:SS" and
"val step N: EPE x px, D1 y%" lines) and, with --real, the `litematch eval --json` reports named
`step_N.json` in a folder (the real pair evaluated at checkpoint N of that run). Hours are wall
hours of the run; a stage-2 run's hours start where the stage-1 run it continues ended (runs
are given in training order; runs after the first start at the first run's end). With
--previous, the rows of an earlier campaign's OUT.csv come first and this campaign's hours start
where that one ended (a campaign spans working sessions: `runs/` does not outlive one). Writes
OUT.csv and OUT.png.
"""
from __future__ import annotations

import argparse
import csv
import json
import re
from datetime import datetime, timedelta
from pathlib import Path

STEP = re.compile(r"^step (\d+) loss [\d.]+ .* (\d\d:\d\d:\d\d)")
VAL = re.compile(r"^val step (\d+): EPE ([\d.]+) px, D1 ([\d.]+)%")


def read_log(path: Path) -> list[dict]:
    """[{step, hours, val_epe, val_d1}] for each validation line, hours since the run's first step line."""
    clock: dict[int, datetime] = {}
    rows = []
    day = 0
    last = None
    for line in path.read_text().splitlines():
        if m := STEP.match(line):
            t = datetime.strptime(m[2], "%H:%M:%S") + timedelta(days=day)
            if last is not None and t < last:          # past midnight
                day, t = day + 1, t + timedelta(days=1)
            clock[int(m[1])], last = t, t
        elif (m := VAL.match(line)) and clock:
            step = int(m[1])
            near = clock[max(k for k in clock if k <= step)] if any(k <= step for k in clock) else min(clock.values())
            rows.append({"step": step, "time": near, "val_epe": float(m[2]), "val_d1": float(m[3])})
    if not rows:
        raise SystemExit(f"{path}: no 'val step' lines; is this a litematch train log?")
    start = min(clock.values())
    first_step = min(clock)
    per_step = (max(clock.values()) - start).total_seconds() / max(1, max(clock) - first_step)
    for r in rows:   # the first step line is at step 20: add the 20 steps before it
        r["hours"] = ((r.pop("time") - start).total_seconds() + first_step * per_step) / 3600
    return rows


def read_real(folder: Path) -> dict[int, dict]:
    """step -> {real_epe, real_d1, real_bad2, sgbm_...} from step_N.json eval reports."""
    out = {}
    for f in sorted(folder.glob("step_*.json")):
        rep = json.loads(f.read_text())["results"]
        step = int(f.stem.split("_")[1])
        row = {}
        for key, prefix in (("model", "real"), ("sgbm", "sgbm")):
            if key in rep:
                agg = rep[key]["aggregate"][rep[key]["default_aggregate"]]["all"]
                row.update({f"{prefix}_{m}": round(agg[m], 3) for m in ("epe", "d1", "bad2")})
        out[step] = row
    return out


def read_previous(path: Path) -> list[dict]:
    """The rows of an earlier OUT.csv, numbers as floats (steps as ints), empty cells dropped."""
    with path.open(newline="") as f:
        return [{k: (v if k == "run" else int(v) if k == "step" else float(v)) for k, v in row.items() if v != ""}
                for row in csv.DictReader(f)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", action="append", required=True, metavar="LABEL=LOG")
    ap.add_argument("--real", action="append", default=[], metavar="LABEL=FOLDER")
    ap.add_argument("--previous", type=Path, metavar="CSV", help="an earlier campaign's OUT.csv to continue")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    real = {label: read_real(Path(p)) for label, p in (r.split("=", 1) for r in args.real)}
    rows = read_previous(args.previous) if args.previous else []
    start = offset = max((r["hours"] for r in rows), default=0.0)
    for i, spec in enumerate(args.run):
        label, path = spec.split("=", 1)
        run = read_log(Path(path))
        for r in run:
            rows.append({"run": label, **r, "hours": round(r["hours"] + offset, 3),
                         **real.get(label, {}).get(r["step"], {})})
        if i == 0:
            offset = start + run[-1]["hours"]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    keys = ["run", "step", "hours", "val_epe", "val_d1", "real_epe", "real_d1", "real_bad2", "sgbm_epe", "sgbm_d1",
            "sgbm_bad2"]
    with args.out.with_suffix(".csv").open("w", newline="") as f:
        w = csv.DictWriter(f, keys, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    plot(rows, args.out.with_suffix(".png"))
    print(f"wrote {args.out.with_suffix('.csv')} and {args.out.with_suffix('.png')} ({len(rows)} points)")


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_val, ax_real) = plt.subplots(1, 2, figsize=(12, 4.2))
    for i, label in enumerate(dict.fromkeys(r["run"] for r in rows)):
        pts = [r for r in rows if r["run"] == label]
        ax_val.plot([r["hours"] for r in pts], [r["val_epe"] for r in pts], marker=".", color=f"C{i}", label=label)
        real = [r for r in pts if "real_epe" in r]
        if real:
            ax_real.plot([r["hours"] for r in real], [r["real_epe"] for r in real], marker="o", color=f"C{i}",
                         label=label)
    sgbm = next((r for r in rows if "sgbm_epe" in r), None)
    if sgbm:
        ax_real.axhline(sgbm["sgbm_epe"], color="k", ls="--", label=f"StereoSGBM ({sgbm['sgbm_epe']:.2f})")
    ax_val.set(xlabel="training hours (2-core CPU)", ylabel="EPE (px)", yscale="log",
               title="trainer validation (held-out synthetic pairs)")
    ax_real.set(xlabel="training hours (2-core CPU)", ylabel="EPE (px)", title="real pair: Middlebury Motorcycle")
    for ax in (ax_val, ax_real):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main()
