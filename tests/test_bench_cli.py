from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner

from litematch_sdk.bench import ROW_KEYS, latency_exponent, parse_size
from litematch_sdk.cli import main


def test_bench_cli_torch_rows(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    res = CliRunner().invoke(main, ["bench", "--size", "64x128", "--warmup", "0", "--runs", "2", "--backend",
                                    "torch", "--threads", "1", "--json", str(out)])
    assert res.exit_code == 0, res.output
    assert "random init" in res.output and "x floor" in res.output
    (row,) = json.loads(out.read_text())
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
