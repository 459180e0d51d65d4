"""Render the docs' tables from the measurements in docs/results/ (and the backend table from the
backend registry), so no figure in README.md, docs/ or export/README.md is typed by hand.

A table sits between marker comments, ``<!-- render: ID -->`` and ``<!-- /render -->``; this script
replaces what is between them with the table `TABLES[ID]` builds, followed by a line naming the
data file and run it came from (the file records the machine, the load and the command).

    python scripts/render_results.py            # rewrite the tables in place
    python scripts/render_results.py --check    # exit 1 naming every file whose tables are stale

`tests/test_docs.py` runs the check.
"""
from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "docs" / "results"
#: The files whose tables this script renders.
DOCS = ("README.md", "export/README.md", "docs/*.md", "docs/*/*.md")
MARKER = re.compile(r"(<!-- render: (?P<id>[a-z0-9-]+) -->\n)(?P<body>.*?)(<!-- /render -->)", re.S)
#: A column: header, then "run:key" (a row's value in another run of the same file, joined on the
#: table's key) or "key", then a format ("{:.2f}") or a function of the value.
Column = tuple[str, str, "str | Callable[[Any], str]"]


@dataclass(frozen=True)
class Table:
    source: str                       # "<file stem>/<run id>" under docs/results/
    columns: Sequence[Column]
    key: str = "method"               # the field naming a row
    rows: Sequence[str] | None = None  # which rows, in this order (by `key`); None: all
    labels: dict[str, str] = field(default_factory=dict)   # display names of key values
    best: Sequence[str] = ()          # headers whose lowest value is set in bold


def load(stem: str) -> dict[str, Any]:
    path = RESULTS / f"{stem}.json"
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise SystemExit(f"{path}: no such results file (docs/results/ holds "
                         f"{', '.join(p.stem for p in sorted(RESULTS.glob('*.json')))})") from None


def run(source: str) -> dict[str, Any]:
    stem, run_id = source.split("/")
    runs = load(stem)["runs"]
    if run_id not in runs:
        raise SystemExit(f"docs/results/{stem}.json has no run {run_id!r} (it has {', '.join(runs)})")
    return runs[run_id]


def _cell(value: Any, fmt: str | Callable[[Any], str]) -> str:
    if value is None:
        return "–"
    return fmt(value) if callable(fmt) else fmt.format(value)


def _value(row: dict[str, Any], spec: str, table: Table) -> Any:
    if ":" not in spec:
        return row.get(spec)
    other, key = spec.split(":")
    stem = table.source.split("/")[0]
    match = [r for r in run(f"{stem}/{other}")["rows"] if r.get(table.key) == row.get(table.key)]
    return match[0].get(key) if match else None


def render_table(table: Table) -> str:
    data = run(table.source)["rows"]
    if table.rows is not None:
        by_key = {r.get(table.key): r for r in data}
        missing = [k for k in table.rows if k not in by_key]
        if missing:
            raise SystemExit(f"{table.source} has no row {', '.join(missing)}")
        data = [by_key[k] for k in table.rows]
    values = [[_value(r, spec, table) for _, spec, _ in table.columns] for r in data]
    best = {i: min(v[i] for v in values if isinstance(v[i], (int, float)))
            for i, (header, _, _) in enumerate(table.columns) if header in table.best}
    lines = ["| " + " | ".join(h for h, _, _ in table.columns) + " |", "|" + "---|" * len(table.columns)]
    for row, vals in zip(data, values):
        cells = []
        for i, (v, (_, spec, fmt)) in enumerate(zip(vals, table.columns)):
            text = table.labels.get(v, str(v)) if spec == table.key else _cell(v, fmt)
            cells.append(f"**{text}**" if i in best and v == best[i] else text)
        lines.append("| " + " | ".join(cells) + " |")
    stem, run_id = table.source.split("/")
    run_ids = dict.fromkeys([run_id] + [spec.split(":")[0] for _, spec, _ in table.columns if ":" in spec])
    lines.append(f"\n<sub>Data: `docs/results/{stem}.json`, run{'s' if len(run_ids) > 1 else ''} "
                 f"{', '.join(f'`{r}`' for r in run_ids)} (machine, load and command recorded there).</sub>")
    return "\n".join(lines)


def backend_table() -> str:
    """What each runtime runs on and in which precisions, from `litematch_sdk.backends.registry`."""
    from litematch_sdk.backends import registry

    lines = ["| `backend=` | what it runs | devices | `precision=` |", "|---|---|---|---|"]
    for s in reversed(registry.BACKENDS):
        lines.append(f"| `{s.name}` | {s.summary} | {', '.join(s.devices)} | {', '.join(s.precisions)} |")
    cpu = ", else ".join(s.name for s in registry.BACKENDS if "cpu" in s.devices)
    cuda = ", else ".join(s.name for s in registry.BACKENDS if "cuda" in s.devices)
    lines.append(f"\n`backend=\"auto\"` takes, on CPU, {cpu}; on CUDA, {cuda} "
                 "(`litematch_sdk.backends.registry.auto_backend`).")
    return "\n".join(lines)


def _flag(command: str, flag: str, default: float) -> float:
    words = command.split()
    return float(words[words.index(flag) + 1]) if flag in words else default


def _history(node: dict[str, Any]) -> list[dict[str, Any]]:
    """A provenance tree's records, every parent (``init``, both ``composed`` parents) before the
    record that started from it; a run two parents share appears once."""
    parents = [node["init"]] if isinstance(node.get("init"), dict) else []
    parents += [p for p in (node.get("composed") or {}).values() if isinstance(p, dict)]
    seen: dict[tuple[Any, Any], dict[str, Any]] = {}
    for record in [r for p in parents for r in _history(p)] + [node]:
        seen.setdefault((record.get("command"), record.get("steps")), record)
    return list(seen.values())


def recipe(name: str) -> str:
    """The training runs behind manifest entry `name`, first run first, from its ``provenance``
    (``init`` nests the run it started from, ``composed`` both parents of a composed start), with the
    wall and thread hours they took."""
    path = REPO / "weights_manifest" / f"{name}.json"
    if not path.is_file():
        raise SystemExit(f"{path}: no manifest entry {name!r}")
    history = _history(json.loads(path.read_text())["provenance"])
    lines, wall, cpu, runs = ["```sh"], 0.0, 0.0, 0
    for i, record in enumerate(history, 1):
        if "composed" in record:
            parents = ", ".join(f"{k} from `{v.get('source')}`" for k, v in record["composed"].items())
            lines += [f"# {i}. composed: {parents}", record["command"]]
            continue
        minutes, threads = _flag(record["command"], "--minutes", 0), _flag(record["command"], "--threads", 1)
        wall, cpu, runs = wall + minutes, cpu + minutes * threads, runs + 1
        lines += [f"# {i}. {minutes:g} min, {record['steps']:,} steps; {record['hardware']}", record["command"]]
    lines.append("```")
    lines.append(f"\n{runs} training runs, {wall / 60:.1f} wall hours, {cpu / 60:.1f} CPU-hours (minutes × torch "
                 f"threads); read from `weights_manifest/{name}.json` (`provenance`).")
    return "\n".join(lines)


F1, F2, MS = "{:.1f}", "{:.2f}", (lambda v: f"{v / 1000:.2f} s")
X = (lambda v: f"{v:.2f}×")
YES = (lambda v: "yes" if v else "no")
STARTERS = {"litematch-base-synth-v5": "litematch-base-synth-v5",
            "litematch-ir-synth-v5": "`ir` (litematch-ir-synth-v5, 4 iterations)", "sgbm": "OpenCV StereoSGBM"}
FULLRES_ROWS = {"litematch-base-synth-v6": "`base` (litematch-base-synth-v6: v5 + full-resolution stage)",
                "litematch-base-synth-v5": "litematch-base-synth-v5",
                "litematch-base-synth-v5 + local search": "litematch-base-synth-v5, `--local-search`"}
XEON, EPYC = "xeon-amx-2026-12-18", "epyc-zen3-2026-12-17"


def _eval_card(name: str) -> Table:
    return Table(f"{XEON}/eval-synthetic", rows=[name, "sgbm"], labels=STARTERS, columns=[
        ("", "method", str), ("synthetic EPE", "epe", F2), ("D1 %", "d1", F1), ("Bad-1 %", "bad1", F1),
        ("Bad-2 %", "bad2", F1), ("noc EPE", "noc_epe", F2), ("real EPE", "eval-middlebury:epe", F2),
        ("real D1 %", "eval-middlebury:d1", F1), ("real Bad-1 %", "eval-middlebury:bad1", F1),
        ("real Bad-2 %", "eval-middlebury:bad2", F1)])


def _speed(variant: str | None) -> Table:
    """The quiet bench rows of one variant (then SGBM's), or, for None, the OpenVINO and SGBM rows."""
    data = run(f"{XEON}/bench-quiet")["rows"]
    rows = [r["label"] for r in data if r["backend"] != "sgbm"
            and (r["variant"] == variant or (variant is None and r["backend"] == "openvino"))]
    rows += [r["label"] for r in data if r["variant"] is None]                                # SGBM last
    return Table(f"{XEON}/bench-quiet", key="label", rows=rows, columns=[
        ("384×1248, 2 threads", "label", str), ("median", "median_ms", MS),
        ("vs onnxruntime f32", "speed_vs_onnxruntime", X), ("peak RSS MB", "peak_mem_mb", "{:,}"),
        ("GMACs", "gmacs", F1)])


TABLES: dict[str, Table | Callable[[], str]] = {
    "headline": Table("epyc-zen3-2026-12-23/eval-synthetic-ls", rows=list(STARTERS), labels=STARTERS,
                      best=("synthetic EPE", "D1 %", "Bad-2 %", "real EPE", "real D1 %", "real Bad-1 %",
                            "real Bad-2 %"),
                      columns=[("", "method", str), ("synthetic EPE", "epe", F2), ("D1 %", "d1", F1),
                               ("Bad-2 %", "bad2", F1), ("real EPE", "eval-middlebury-ls:epe", F2),
                               ("real D1 %", "eval-middlebury-ls:d1", F1),
                               ("real Bad-1 %", "eval-middlebury-ls:bad1", F1),
                               ("real Bad-2 %", "eval-middlebury-ls:bad2", F1)]),
    "fullres": Table("epyc-zen3-2026-12-23/eval-synthetic-fullres",
                     rows=list(FULLRES_ROWS), labels=FULLRES_ROWS,
                     best=("synthetic EPE", "D1 %", "Bad-1 %", "Bad-2 %", "real EPE", "real D1 %", "real Bad-1 %",
                           "real Bad-2 %"),
                     columns=[("", "method", str), ("synthetic EPE", "epe", F2), ("D1 %", "d1", F1),
                              ("Bad-1 %", "bad1", F1), ("Bad-2 %", "bad2", F1),
                              ("real EPE", "eval-middlebury-fullres:epe", F2),
                              ("real D1 %", "eval-middlebury-fullres:d1", F1),
                              ("real Bad-1 %", "eval-middlebury-fullres:bad1", F1),
                              ("real Bad-2 %", "eval-middlebury-fullres:bad2", F1)]),
    "card-base-eval": _eval_card("litematch-base-synth-v5"),
    "card-ir-eval": _eval_card("litematch-ir-synth-v5"),
    "speed": _speed(None),
    "card-base-speed": _speed("base"),
    "card-ir-speed": _speed("ir"),
    "scale": Table(f"{XEON}/eval-scale", key="scale", best=("EPE", "D1 %", "Bad-1 %", "Bad-2 %"),
                   labels={1.0: "1 (default)", None: "SGBM"}, columns=[
                       ("`--scale`", "scale", "{:g}"), ("EPE", "epe", F2), ("D1 %", "d1", F2),
                       ("Bad-1 %", "bad1", F2), ("Bad-2 %", "bad2", F2), ("network pixels", "network_pixels", X)]),
    "speed-quality": Table(f"{XEON}/speed-quality", key="label", columns=[
        ("", "label", str), ("real pair 741×500: ms", "real_ms", "{:,}"), ("EPE", "real_epe", F2),
        ("Bad-2 %", "real_bad2", F1), ("synthetic 256×512: ms", "synthetic_ms", "{:,}"), ("EPE", "synthetic_epe", F2),
        ("Bad-2 %", "synthetic_bad2", F1)]),
    "first-run": Table(f"{XEON}/first-run", key="label", columns=[
        ("first / steady", "label", str), ("target", "target", lambda v: f"≤ {v:g}×"),
        ("base, OpenVINO", "base_openvino", X), ("base, onnxruntime", "base_onnxruntime", X),
        ("IR(4), OpenVINO", "ir_openvino", X), ("IR(4), onnxruntime", "ir_onnxruntime", X)]),
    "bf16-accuracy": Table(f"{XEON}/bf16-accuracy", key="backend", columns=[
        ("bf16 against f32", "backend", str), ("bundled pair px", "bundled_px", "{:.3f}"),
        ("real pair at 256 px", "real256_px", "{:.3f}"), ("16 held-out pairs", "heldout_px", "{:.3f}")]),
    "trust-filters": Table("epyc-zen3-2026-12-23/trust-filters", key="filter", columns=[
        ("filter (base v5)", "filter", str), ("synthetic: kept %", "syn_kept", F1), ("EPE", "syn_epe", F2),
        ("D1 %", "syn_d1", F1), ("Bad-1 %", "syn_bad1", F1), ("occluded dropped %", "occluded_dropped", F1),
        ("real: kept %", "real_kept", F1), ("EPE", "real_epe", F2), ("D1 %", "real_d1", F1),
        ("Bad-1 %", "real_bad1", F1)]),
    "speed-all": Table(f"{XEON}/bench-quiet", key="label", columns=[
        ("384×1248, 2 threads, quiet", "label", str), ("median", "median_ms", MS),
        ("vs onnxruntime f32", "speed_vs_onnxruntime", X), ("peak RSS MB", "peak_mem_mb", "{:,}"),
        ("GMACs", "gmacs", F1), ("× matmul floor", "ratio_to_floor", F2)]),
    "epyc-bench": Table(f"{EPYC}/bench-loaded", key="label", columns=[
        ("384×1248, 1 thread, loaded", "label", str), ("median", "median_ms", (lambda v: f"{v / 1000:.1f} s")),
        ("fastest", "fastest_ms", (lambda v: f"{v / 1000:.1f} s")), ("vs onnxruntime f32", "speed_vs_onnxruntime", X),
        ("peak RSS MB", "peak_mem_mb", "{:,}"), ("GMACs", "gmacs", F1)]),
    "int8-interleaved": Table(f"{EPYC}/int8-interleaved", key="label", columns=[
        ("384×1248, 1 thread, interleaved", "label", str), ("median", "median_ms", (lambda v: f"{v / 1000:.1f} s")),
        ("vs onnxruntime f32", "speed_vs_onnxruntime", X), ("vs OpenVINO f32", "speed_vs_openvino_f32", X),
        (r"mean \|Δd\| px", "mean_abs_diff_px", str)]),
    "xeon-backend-bf16": Table("xeon-amx-2026-12-15/backend-speed-bf16", key="precision", columns=[
        ("OpenVINO, 2 threads, loaded", "precision", str),
        ("vs onnxruntime f32, run 1", "speed_vs_onnxruntime_run1", X), ("run 2", "speed_vs_onnxruntime_run2", X),
        ("fastest round, run 1", "fastest_round_run1", X)]),
    "error-regions": Table(f"{XEON}/error-regions", key="region", columns=[
        ("real pair, region", "region", str), ("share %", "share", F1),
        *[col for who, label in (("base", "base"), ("base_s15", "at scale 1.5"), ("sgbm", "SGBM"))
          for col in ((f"{label}: median px", f"{who}_median_px", F2), ("Bad-1 %", f"{who}_bad1", F1),
                      ("points", f"{who}_bad1_points", F1))]]),
    "serve-load": Table("xeon-amx-2026-12-15/serve-load", key="workers",
                        labels={1: "`--workers 1`", 2: "`--workers 2`"},
                        columns=[("", "workers", str), ("requests/s", "requests_per_s", F1), ("200s/s", "ok_per_s", F1),
                                 ("503 share %", "share_503", "{:g}"), ("200s p50 ms", "ok_p50_ms", "{:,}"),
                                 ("p99", "ok_p99_ms", "{:,}"), ("503s p50 ms", "busy_p50_ms", "{:g}"),
                                 ("p99", "busy_p99_ms", "{:g}"), ("peak RSS MB", "peak_rss_mb", "{:g}"),
                                 ("RSS early MB", "rss_early_mb", F1), ("late", "rss_late_mb", F1),
                                 ("lost", "lost", "{:g}")]),
    "ray-scaling": Table("xeon-amx-2026-12-15/ray-scaling", key="workers", columns=[
        ("workers", "workers", str), ("wall s", "wall_s", F1), ("pairs/s, wall", "pairs_per_s_wall", F2),
        ("pairs/s, steady", "pairs_per_s_steady", F2)]),
    "train-ddp": Table("xeon-amx-2026-12-15/train-ddp", key="processes", columns=[
        ("processes", "processes", str), ("s/step", "s_per_step", "{:.3f}"), ("pairs/s", "pairs_per_s", F2)]),
    "disparity-range": Table("epyc-zen3-2026-12-23/disparity-range", key="pair", columns=[
        ("ground truth", "pair", str), ("max px", "max_gt_px", F1), ("> 192 px %", "beyond_max_disp_pct", F1),
        ("in the top bins %", "top_bins_pct", F1), ("warns", "warns", YES),
        ("at scale 0.5", "warns_at_half_scale", YES)]),
    "backends": backend_table,
}


def render(text: str, where: str = "") -> str:
    """`text` with every marked table rebuilt."""
    def one(m: re.Match[str]) -> str:
        table = TABLES.get(m["id"])
        if m["id"].startswith("recipe-"):
            return f"{m.group(1)}{recipe(m['id'].removeprefix('recipe-'))}\n{m.group(4)}"
        if table is None:
            raise SystemExit(f"{where}: unknown table {m['id']!r}; scripts/render_results.py knows {', '.join(TABLES)}")
        body = table() if callable(table) else render_table(table)
        return f"{m.group(1)}{body}\n{m.group(4)}"

    return MARKER.sub(one, text)


def doc_files() -> list[Path]:
    return sorted({p for pattern in DOCS for p in REPO.glob(pattern)})


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="Change nothing; exit 1 if a table is stale.")
    args = parser.parse_args(argv)
    stale = []
    for path in doc_files():
        text = path.read_text()
        new = render(text, str(path.relative_to(REPO)))
        if new != text:
            stale.append(str(path.relative_to(REPO)))
            if not args.check:
                path.write_text(new)
    if stale:
        verb = "stale (run python scripts/render_results.py)" if args.check else "rewritten"
        print(f"{verb}: {', '.join(stale)}", file=sys.stderr)
    return 1 if stale and args.check else 0


if __name__ == "__main__":
    sys.exit(main())
