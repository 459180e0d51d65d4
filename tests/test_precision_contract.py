"""The accuracy contract: its verdict on known disparities, the CPU classes, and the registry's per-class
`auto` rows tied to the tables that measured them."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from litematch_sdk.backends import openvino_backend, planning, registry
from litematch_sdk.core import precision
from litematch_sdk.core.precision import CONTRACT, cpu_class, native

ROOT = Path(__file__).resolve().parents[1]


def _contract_module():
    spec = importlib.util.spec_from_file_location("precision_contract", ROOT / "benchmarks" / "precision_contract.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class _Pair:
    def __init__(self, disp: np.ndarray):
        self.disp, self.valid = disp, np.ones(disp.shape, bool)


def test_contract_verdict_on_known_changes() -> None:
    """EPE may move by 0.03 px and each of Bad-1, Bad-2, D1 by 0.3 points: 0.2 % of the pixels moved past
    every threshold is within it, 1 % moved past the 1-px one is not, though the EPE change (0.02 px) is
    within it both times."""
    compare = _contract_module().compare
    gt = np.full((100, 100), 20.0, np.float32)
    ref = gt + 0.5                                                   # EPE 0.5, no Bad-1 pixel
    for moved, within in ((20, True), (100, False)):
        test = ref.copy()
        test.ravel()[:moved] += 200 / moved                          # +10 px on 0.2 %, +2 px on 1 %: EPE +0.02
        row = compare([ref], [test], [_Pair(gt)])
        assert row["change"]["epe"] == pytest.approx(0.02, abs=1e-6)
        assert row["change"]["bad1"] == pytest.approx(moved / 100) and row["within"] is within
        assert row["fidelity"]["mean_abs_delta_px"] == pytest.approx(0.02, abs=1e-6)
        assert row["fidelity"]["their_share_of_mean_pct"] == pytest.approx(100)
    assert CONTRACT == {"epe": 0.03, "bad1": 0.3, "bad2": 0.3, "d1": 0.3}


@pytest.mark.parametrize("flags, name, bf16", [
    ({"avx2", "fma"}, "avx2", False),
    ({"avx2", "avx512f"}, "avx512", False),
    ({"avx2", "avx512f", "avx512_vnni"}, "avx512-vnni", False),
    ({"avx512f", "avx512_vnni", "avx512_bf16"}, "avx512-bf16", True),
    ({"avx512f", "avx512_bf16", "amx_bf16", "amx_int8"}, "amx", True),
    (set(), "generic", False),
])
def test_cpu_class_and_native_precisions(flags: set[str], name: str, bf16: bool) -> None:
    flags = frozenset(flags)
    assert cpu_class(flags) == name and native("bf16", flags) is bf16
    assert native("f32", flags) and native("int8", flags) and not native("f16", flags)


def test_each_auto_row_is_what_its_table_measured() -> None:
    """Every per-class row names a runtime and precision it runs, and its table (written by the row's
    command) found that choice the fastest within contract, at the ratio the row records."""
    assert precision.AUTO_BY_CPU_CLASS, "no CPU class measured"
    for klass, row in precision.AUTO_BY_CPU_CLASS.items():
        assert klass in {c for c, _ in precision.CPU_CLASSES} and row.backend in registry.names()
        assert row.precision in registry.spec(row.backend).precisions
        table = json.loads((ROOT / row.table).read_text())
        assert table["machine"]["cpu_class"] == klass and table["command"] == row.command
        assert table["fastest_within_contract"]["choice"] == f"{row.backend} {row.precision}"
        assert table["fastest_within_contract"]["x_onnxruntime_f32"] == pytest.approx(row.x_onnxruntime_f32, abs=0.005)
        cells = [r for r in table["rows"] if r.get("within_contract")]
        assert all(r["nonfinite_on_sample"] == 0 for r in cells)


def test_openvino_auto_follows_the_class_row(monkeypatch: pytest.MonkeyPatch) -> None:
    """``backend="auto"`` picks the backend of its CPU class's row and OpenVINO's auto compiles the row's
    precision (f32 for a class nobody measured)."""
    for klass, row in precision.AUTO_BY_CPU_CLASS.items():
        monkeypatch.setattr(precision, "cpu_flags", lambda k=klass: frozenset(dict(precision.CPU_CLASSES)[k].split()))
        assert precision.auto_choice() == row
        if registry.available(registry.spec(row.backend), "cpu"):
            assert registry.auto_backend("cpu", graph=False, random_init=False) == row.backend
        assert planning._precision(row.backend, "auto") == row.precision          # what StereoMatcher passes on
        if row.backend == "openvino":
            assert openvino_backend.resolve_precision("auto") == row.precision
    monkeypatch.setattr(precision, "cpu_flags", lambda: frozenset())
    assert precision.auto_choice() == precision.DEFAULT_AUTO and openvino_backend.resolve_precision("auto") == "f32"
    assert planning._precision("openvino", "auto") == registry.spec("openvino").auto_precision == "f32"


def test_speed_targets_table_says_what_is_met_and_whether_it_was_quiet() -> None:
    spec = importlib.util.spec_from_file_location("speed_targets", ROOT / "benchmarks" / "speed_targets.py")
    targets = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(targets)

    def row(backend: str, prec: str | None, ms: float, size: str = "384x1248", load: float = 0.3, **kw) -> dict:
        return {"backend": backend, "precision": prec, "median_ms": ms, "size": size, "peak_mem_mb": 900.0,
                "machine": {"loadavg_start": [load, 0, 0], "loadavg_end": [load, 0, 0]}, **kw}

    main = [row("onnxruntime", "f32", 2400, gmacs=82, ratio_to_floor=2.6),
            row("openvino", "f32", 1200, gmacs=82, ratio_to_floor=1.3), row("sgbm", None, 100)]
    sweep = [row("openvino", "f32", ms, size, latency_exponent=1.02, load=2.0)
             for ms, size in ((300, "256x512"), (1200, "1088x1920"))]
    table, verdicts = targets.report(main, sweep, 2)
    assert verdicts["fastest"] == "openvino f32" and verdicts["fastest_x_onnxruntime_f32"] == 2.0
    assert "| fastest_x_onnxruntime_f32 | >= 1.8 | 2.00 | True (not quiet: re-run quietly) |" in table
    assert "| openvino_f32_x_floor | <= 1.4 | 1.30 | True (not quiet" in table
    assert "| peak_mem_mb_at_1088x1920 | <= 2048 | 900.00 | True (not quiet" in table
    assert "| openvino | f32 | 1.200 s | 2.00 | 1.30 |" in table and "| 1088x1920 | 1.200 s | 900 MB |" in table
    assert "0.30-2.00 (NOT quiet" in table                       # the sweep ran at load 2
    quiet, _ = targets.report(main, [{**r, "machine": main[0]["machine"]} for r in sweep], 2)
    assert "(quiet)" in quiet and "| latency_exponent | <= 1.03 | 1.02 | True |" in quiet
