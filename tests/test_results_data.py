"""docs/results/ takes what `litematch bench --json` and `litematch eval --json` write
(scripts/add_results.py), and scripts/render_results.py renders a docs table from the run."""
from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _script(name: str):
    spec = importlib.util.spec_from_file_location(name, REPO / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module                 # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def _bench_row(backend: str, precision: str | None, median: float, cpu: str = "Intel Xeon", load: float = 0.2) -> dict:
    machine = {"cpu": cpu, "cpu_flags": ["avx2", "amx_bf16"], "cpu_count": 2, "threads": 2,
               "loadavg_start": [load, 0.3, 0.3], "loadavg_end": [load + 0.1, 0.3, 0.3], "loadavg_1min": load}
    return {"backend": backend, "precision": precision, "variant": None if backend == "sgbm" else "base",
            "iters": None, "size": "384x1248", "median_ms": median, "peak_mem_mb": 900.0, "machine": machine,
            "times_ms": [median, median]}


EVAL = {"command": "litematch eval --dataset synthetic --model base --baseline sgbm --json eval.json",
        "dataset": "synthetic", "pairs": 16, "size": "256x512", "model": "litematch-base-synth-v5",
        "weights_sha256": "a" * 64, "random_weights": False,
        "results": {"model": {"aggregate": {"image": {"all": {"epe": 4.25, "d1": 14.0}, "noc": {"epe": 3.4}}}},
                    "sgbm": {"aggregate": {"image": {"all": {"epe": 6.7, "d1": 16.9}, "noc": {"epe": 3.7}}}}}}


def test_a_bench_report_becomes_a_run_with_its_machine_and_load(tmp_path: Path) -> None:
    add = _script("add_results").add
    report = tmp_path / "bench.json"
    report.write_text(json.dumps([_bench_row("openvino", "f32", 1460.0), _bench_row("sgbm", None, 120.0)]))
    dest = add(report, "xeon-amx", "bench-quiet", what="latency", command="litematch bench ...", date="2027-01-02",
               results=tmp_path)
    doc = json.loads(dest.read_text())
    assert dest.name == "xeon-amx-2027-01-02.json"
    assert doc["machine"] == {"class": "xeon-amx", "cpu": "Intel Xeon", "cpu_flags": ["avx2", "amx_bf16"], "cores": 2}
    run = doc["runs"]["bench-quiet"]
    assert run["load"] == pytest.approx([0.2, 0.3]) and (run["quiet"], run["command"]) == (True, "litematch bench ...")
    assert [(r["label"], r["median_ms"]) for r in run["rows"]] == [("base, openvino f32", 1460.0), ("sgbm", 120.0)]
    assert "machine" not in run["rows"][0] and "times_ms" not in run["rows"][0]
    with pytest.raises(SystemExit, match="already has a run 'bench-quiet'"):
        add(report, "xeon-amx", "bench-quiet", what="", date="2027-01-02", results=tmp_path)
    other = tmp_path / "other.json"
    other.write_text(json.dumps([_bench_row("torch", "f32", 9000.0, cpu="AMD EPYC", load=4.0)]))
    with pytest.raises(SystemExit, match="ran on another machine"):
        add(other, "xeon-amx", "bench-loaded", what="", date="2027-01-02", results=tmp_path)
    loaded = add(other, "epyc-zen3", "bench-loaded", what="", date="2027-01-02", results=tmp_path)
    assert json.loads(loaded.read_text())["runs"]["bench-loaded"]["quiet"] is False


def test_an_eval_report_becomes_rows_that_render_as_a_docs_table(tmp_path: Path, monkeypatch) -> None:
    add = _script("add_results").add
    report = tmp_path / "eval.json"
    report.write_text(json.dumps(EVAL))
    dest = add(report, "xeon-amx", "eval-synthetic", what="16 pairs", date="2027-01-02", results=tmp_path)
    run = json.loads(dest.read_text())["runs"]["eval-synthetic"]
    assert run["command"] == EVAL["command"]
    assert run["rows"] == [{"method": "litematch-base-synth-v5", "epe": 4.25, "d1": 14.0, "noc_epe": 3.4},
                           {"method": "sgbm", "epe": 6.7, "d1": 16.9, "noc_epe": 3.7}]
    render = _script("render_results")
    monkeypatch.setattr(render, "RESULTS", tmp_path)
    table = render.Table("xeon-amx-2027-01-02/eval-synthetic", best=("EPE",),
                         columns=[("", "method", str), ("EPE", "epe", "{:.2f}"), ("noc EPE", "noc_epe", "{:.2f}")])
    lines = render.render_table(table).splitlines()
    assert lines[2:4] == ["| litematch-base-synth-v5 | **4.25** | 3.40 |", "| sgbm | 6.70 | 3.70 |"]
    assert "`docs/results/xeon-amx-2027-01-02.json`, run `eval-synthetic`" in lines[-1]


def test_a_file_that_is_no_report_is_refused(tmp_path: Path) -> None:
    bad = tmp_path / "x.json"
    bad.write_text(json.dumps({"rows": []}))
    with pytest.raises(SystemExit, match="neither a `litematch bench --json` nor a `litematch eval --json` report"):
        _script("add_results").add(bad, "xeon-amx", "r", what="", results=tmp_path)
