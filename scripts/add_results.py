"""Add a `litematch bench --json` or `litematch eval --json` report to docs/results/ as one run, so
the docs can quote it through `scripts/render_results.py` instead of typing the figures.

    litematch bench --variant base --backend all --size 384x1248 --threads 2 --baseline sgbm --json base.json
    python scripts/add_results.py base.json --machine-class xeon-amx --run bench-quiet \\
        --what "latency at 384x1248, 2 threads" --command "litematch bench --variant base ..."
    litematch eval --dataset synthetic --model base --baseline sgbm --json eval.json
    python scripts/add_results.py eval.json --machine-class xeon-amx --run eval-synthetic

The run goes to docs/results/<machine class>-<date>.json (today, UTC, unless --date), created if
new; a bench report's machine facts and load averages are recorded with it, an eval report's
command with its rows (the model's metrics and each baseline's, as the manifest records them).
"""
from __future__ import annotations

import argparse
import datetime
import json
import sys
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "docs" / "results"
#: Load average above which `litematch bench` calls a machine loaded (its own refusal threshold).
QUIET_LOAD = 0.5


def _label(row: dict[str, Any]) -> str:
    """"base, openvino f32" / "ir(4), torch bf16" / "sgbm": a bench row's name in a docs table."""
    model = row.get("variant") or ""
    if row.get("iters") is not None:
        model += f"({row['iters']})"
    return ", ".join(s for s in (model, f"{row['backend']} {row.get('precision') or ''}".strip()) if s)


def bench_run(rows: list[dict[str, Any]], what: str, command: str | None) -> tuple[dict[str, Any], dict[str, Any]]:
    """(machine facts, run) from the rows `litematch bench --json` writes."""
    machine = rows[0]["machine"]
    loads = [v for r in rows for v in (r["machine"].get("loadavg_start") or [None])[:1] if v is not None]
    loads += [v for r in rows for v in (r["machine"].get("loadavg_end") or [None])[:1] if v is not None]
    kept = [{"label": _label(r), **{k: v for k, v in r.items() if k not in ("machine", "times_ms")}} for r in rows]
    run = {"what": what, "command": command, "load": [min(loads), max(loads)] if loads else None,
           "quiet": bool(loads) and max(loads) <= QUIET_LOAD, "rows": kept}
    facts = {"cpu": machine.get("cpu"), "cpu_flags": machine.get("cpu_flags"), "cores": machine.get("cpu_count"),
             "gpu": machine.get("gpu")}
    return facts, run


def eval_run(report: dict[str, Any], what: str) -> dict[str, Any]:
    """A run from what `litematch eval --json` writes: one row for the model, one per baseline."""
    from litematch_sdk.weights.manifest import metrics_from_eval

    (values,) = metrics_from_eval(report).values()
    baselines = [m for m in report["results"] if m != "model"]
    rows = [{"method": report["model"], **{k: v for k, v in values.items()
                                           if k != "command" and not k.startswith(tuple(f"{b}_" for b in baselines))}}]
    rows += [{"method": b, **{k.removeprefix(f"{b}_"): v for k, v in values.items() if k.startswith(f"{b}_")}}
             for b in baselines]
    return {"what": what, "command": report["command"], "rows": rows}


def add(report_path: Path, machine_class: str, run_id: str, *, what: str, command: str | None = None,
        date: str | None = None, replace: bool = False, results: Path = RESULTS) -> Path:
    """Write `report_path` as run `run_id` of ``results/<machine_class>-<date>.json``; return that file."""
    report = json.loads(report_path.read_text())
    if isinstance(report, list) and report and "machine" in report[0]:
        facts, run = bench_run(report, what, command)
    elif isinstance(report, dict) and "results" in report:
        facts, run = {}, eval_run(report, what)
    else:
        raise SystemExit(f"{report_path}: neither a `litematch bench --json` nor a `litematch eval --json` report")
    date = date or datetime.datetime.now(datetime.timezone.utc).date().isoformat()
    dest = results / f"{machine_class}-{date}.json"
    doc = json.loads(dest.read_text()) if dest.exists() else {"machine": {"class": machine_class}, "date": date,
                                                               "runs": {}}
    if run_id in doc["runs"] and not replace:
        raise SystemExit(f"{dest} already has a run {run_id!r}; pick another --run or pass --replace")
    known = {k: v for k, v in doc["machine"].items() if k in facts and v is not None}
    clash = {k: (v, facts[k]) for k, v in known.items() if facts[k] is not None and facts[k] != v}
    if clash:
        raise SystemExit(f"{report_path} ran on another machine than {dest} records ({clash}); "
                         "use another --machine-class")
    doc["machine"].update({k: v for k, v in facts.items() if v is not None})
    doc["runs"][run_id] = run
    results.mkdir(parents=True, exist_ok=True)
    dest.write_text(json.dumps(doc, indent=1, ensure_ascii=False) + "\n")
    return dest


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("report", type=Path, help="a `litematch bench --json` or `litematch eval --json` file")
    p.add_argument("--machine-class", required=True, help="e.g. xeon-amx, epyc-zen3, h100: names the file")
    p.add_argument("--run", required=True, help="the run's id, as a docs table's source names it")
    p.add_argument("--what", default="", help="one line: what the run measures")
    p.add_argument("--command", default=None, help="the command that wrote the report (bench does not record it)")
    p.add_argument("--date", default=None, help="YYYY-MM-DD [default: today, UTC]")
    p.add_argument("--replace", action="store_true", help="overwrite a run of the same id")
    args = p.parse_args(argv)
    dest = add(args.report, args.machine_class, args.run, what=args.what, command=args.command, date=args.date,
               replace=args.replace)
    print(f"wrote run {args.run!r} to {dest.relative_to(REPO) if dest.is_relative_to(REPO) else dest}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
