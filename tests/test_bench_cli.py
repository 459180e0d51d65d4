from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner

from litematch_sdk.cli import main
from litematch_sdk.evaluation.latency import ROW_KEYS, latency_exponent, parse_size


def loads(monkeypatch: pytest.MonkeyPatch, *values: tuple[float, float, float]) -> None:
    """The load averages `litematch bench` reads, one after the other (the last one stays)."""
    said = list(values)
    monkeypatch.setattr("litematch_sdk.evaluation.latency.load_average", lambda: said.pop(0) if len(said) > 1
                        else said[0])


def test_bench_cli_torch_rows(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """On a loaded machine bench measures, says so loudly (stderr and the report), and the JSON records
    the load at start and end with the warning, the CPU model, its speed flags and the threads."""
    from litematch_sdk.core import hardware

    loads(monkeypatch, (1.5, 1.0, 0.8), (1.7, 1.1, 0.9))
    monkeypatch.setattr(hardware, "_cpuinfo", lambda: "model name\t: Test CPU 9000\nflags\t\t: fpu sse avx2 fma "
                        "avx512f avx512_vnni amx_tile amx_bf16 avx_vnni\n")
    hardware.cpu_flags.cache_clear()
    out = tmp_path / "bench.json"
    try:
        res = CliRunner().invoke(main, ["bench", "--size", "64x128", "--warmup", "0", "--runs", "2", "--backend",
                                        "torch", "--threads", "1", "--json", str(out)])
    finally:
        hardware.cpu_flags.cache_clear()
    assert res.exit_code == 0, res.output
    assert "random init" in res.output and "x floor" in res.output
    assert "WARNING: the 1-minute load average is 1.50, above 0.5" in res.stderr and "--strict" in res.stderr
    assert "WARNING: measured under load: the 1-minute load average is 1.50" in res.stdout
    assert "Test CPU 9000 (amx_bf16 amx_tile avx2 avx512_vnni avx512f avx_vnni)" in res.stdout
    assert "load average 1.50 -> 1.70 from start to end" in res.stdout
    (row,) = json.loads(out.read_text())
    machine = row["machine"]
    assert (machine["loadavg_start"], machine["loadavg_end"]) == ([1.5, 1.0, 0.8], [1.7, 1.1, 0.9])
    assert machine["load_warning"].startswith("the 1-minute load average is 1.50, above 0.5")
    assert machine["cpu"] == "Test CPU 9000" and machine["threads"] == 1
    assert machine["cpu_flags"] == ["amx_bf16", "amx_tile", "avx2", "avx512_vnni", "avx512f", "avx_vnni"]
    assert set(ROW_KEYS) <= set(row)
    assert (row["backend"], row["variant"], row["iters"], row["size"]) == ("torch", "base", None, "64x128")
    assert row["threads"] == 1 and row["device"] == "cpu" and len(row["times_ms"]) == 2
    for key in ("median_ms", "p90_ms", "fps", "peak_mem_mb", "gmacs", "gmac_per_s", "floor_ms", "ratio_to_floor"):
        assert row[key] > 0, key
    assert row["p90_ms"] >= row["median_ms"]
    assert row["fps"] == pytest.approx(1000 / row["median_ms"])
    assert row["floor_ms"] == pytest.approx(row["gmacs"] / row["matmul_gmac_per_s"] * 1000)


def test_latency_exponent_fits_a_power_law() -> None:
    pixels = [64 * 128, 128 * 256, 256 * 512]
    assert latency_exponent(pixels, [3e-4 * p ** 1.2 for p in pixels]) == pytest.approx(1.2)
    with pytest.raises(ValueError, match="at least two different sizes"):
        latency_exponent([100, 100], [1.0, 2.0])


def test_parse_size() -> None:
    assert parse_size("384x1248") == (384, 1248)
    with pytest.raises(ValueError, match="write HEIGHTxWIDTH"):
        parse_size("0x5")


def test_bench_strict_refuses_to_start_on_a_busy_machine(monkeypatch: pytest.MonkeyPatch) -> None:
    loads(monkeypatch, (0.51, 0.2, 0.1))
    res = CliRunner().invoke(main, ["bench", "--backend", "torch", "--size", "64x128", "--strict"])
    assert res.exit_code == 1 and "Traceback" not in res.output
    assert "the 1-minute load average is 0.51, above 0.5" in res.output and "drop --strict" in res.output
    assert "matmul floor" not in res.output and "measuring" not in res.output      # nothing was measured
    res = CliRunner().invoke(main, ["bench", "--backend", "torch", "--size", "64x128", "--strict", "--allow-load"])
    assert res.exit_code == 2 and "contradict" in res.output


def test_a_quiet_machine_passes_and_an_unknown_load_is_warned_about(monkeypatch: pytest.MonkeyPatch) -> None:
    from litematch_sdk.evaluation.latency import check_quiet

    said: list[str] = []
    for load in ((0.5, 3.0, 3.0), (0.0, 0.0, 0.0)):       # the 5 and 15-minute averages do not count
        loads(monkeypatch, load)
        assert check_quiet(True, said.append) == (load, None)
    loads(monkeypatch, None)
    assert check_quiet(True, said.append)[0] is None                # unknown: warned about, even under --strict
    assert said == ["WARNING: this OS reports no load average; make sure nothing else runs during the benchmark"]


@pytest.mark.parametrize("args, message", [
    (["--size", "100x200"], "multiples of 32; use e.g. 128x224"),
    (["--size", "64x128", "--sizes", "64x128,96x192"], "either --size or --sizes"),
    (["--variant", "base", "--iters", "3"], "iters applies only to the 'ir' variant"),
])
def test_bench_cli_argument_errors(args: list[str], message: str) -> None:
    res = CliRunner().invoke(main, ["bench", "--backend", "torch", *args])
    assert res.exit_code == 1 and message in res.output


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_bench_cuda_without_cuda_is_a_clear_error() -> None:
    res = CliRunner().invoke(main, ["bench", "--backend", "torch", "--device", "cuda"])
    assert res.exit_code == 1 and "CUDA is not available" in res.output and "--device cpu" in res.output


def test_bench_plot_without_matplotlib_names_the_install(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setitem(sys.modules, "matplotlib", None)      # as if not installed
    res = CliRunner().invoke(main, ["bench", "--backend", "torch", "--plot", str(tmp_path / "p.png")])
    assert res.exit_code == 1 and "pip install matplotlib" in res.output
    assert not (tmp_path / "p.png").exists()


# --------------------------------------------------------------------------- OpenVINO rows and precision

def test_all_backends_give_openvino_rows_in_bf16_and_f32(monkeypatch: pytest.MonkeyPatch) -> None:
    from litematch_sdk.evaluation.latency import BACKENDS, BenchConfig, BenchError, targets

    monkeypatch.setattr("litematch_sdk.backends.openvino_backend.native_bf16", lambda core: True)
    assert targets(BenchConfig(backends=BACKENDS)) == [("torch", "f32"), ("onnxruntime", "f32"),
                                                       ("openvino", "bf16"), ("openvino", "f32")]
    assert targets(BenchConfig(backends=("openvino",), precision="bf16")) == [("openvino", "bf16")]
    monkeypatch.setattr("litematch_sdk.backends.openvino_backend.native_bf16", lambda core: False)
    said: list[str] = []
    assert targets(BenchConfig(backends=("openvino",)), said.append) == [("openvino", "f32")]
    assert said == ["no openvino bf16 row: this CPU has no native bf16 (AMX / AVX512-BF16); OpenVINO's auto "
                    "precision is f32 on every CPU"]
    assert targets(BenchConfig(backends=("torch", "openvino"), precision="bf16"), said.append) == [
        ("torch", "bf16"), ("openvino", "f32")]                  # what the backend compiles without native bf16
    assert said[1] == ("openvino bf16 is measured in f32: this CPU has no native bf16 (AMX / AVX512-BF16), so "
                       "OpenVINO compiles a forced bf16 in f32 here")
    with pytest.raises(BenchError, match="onnxruntime runs the f32 graph only"):
        targets(BenchConfig(backends=("onnxruntime",), precision="bf16"))
    monkeypatch.setitem(sys.modules, "openvino", None)
    notes: list[str] = []
    assert targets(BenchConfig(backends=BACKENDS), notes.append) == [("torch", "f32"), ("onnxruntime", "f32")]
    assert "pip install 'litematch-sdk[openvino]'" in notes[0]
    with pytest.raises(BenchError, match=r"litematch-sdk\[openvino\]"):
        targets(BenchConfig(backends=("openvino",)))


def test_an_openvino_measurement_times_the_graph(tiny_graph: Path) -> None:
    from litematch_sdk.evaluation.latency import Measurement, measure

    out = measure(Measurement("openvino", "f32", "base", None, (64, 128), 1, 2, 1, "cpu", str(tiny_graph)))
    assert len(out["times_ms"]) == 2 and min(out["times_ms"]) > 0 and out["setup_ms"] > 0
    assert out["peak_mem_mb"] > 0


def test_speed_ratios_compare_with_the_f32_rows_of_the_same_size() -> None:
    from litematch_sdk.evaluation.latency import add_speed_ratios

    rows = [{"backend": b, "precision": p, "size": s, "median_ms": ms} for b, p, s, ms in (
        ("torch", "f32", "64x128", 300.0), ("onnxruntime", "f32", "64x128", 200.0),
        ("openvino", "bf16", "64x128", 50.0), ("openvino", "f32", "96x192", 80.0))]
    add_speed_ratios(rows)
    assert rows[1]["speed_vs_torch"] == 1.5 and "speed_vs_onnxruntime" not in rows[1]
    assert (rows[2]["speed_vs_torch"], rows[2]["speed_vs_onnxruntime"]) == (6.0, 4.0)
    assert "speed_vs_torch" not in rows[0] and "speed_vs_onnxruntime" not in rows[3]
