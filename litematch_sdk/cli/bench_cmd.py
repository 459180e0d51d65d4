"""`litematch bench`: latency, memory and compute efficiency of the network per backend."""
from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

import click

from ..backends import registry
from ..evaluation.latency import QUIET_LOAD, WEIGHTS_NOTE, BenchConfig, BenchError, format_size, plot_latency, run_bench
from .common import SizeParam, check_output_file, device_option, format_table, precision_option, write_json

DEFAULT_SIZE = (384, 1248)


def _require_matplotlib() -> None:
    if importlib.util.find_spec("matplotlib") is None:
        raise click.ClickException("--plot needs matplotlib, which litematch-sdk does not depend on: "
                                   "pip install matplotlib (or drop --plot and plot the --json rows yourself)")


def _report(rows: list[dict[str, Any]]) -> str:
    header = ("backend", "precision", "size", "median ms", "p90 ms", "FPS", "peak MB", "GMAC", "GMAC/s", "floor ms",
              "x floor")
    table = format_table(header, [(r["backend"], r["precision"], r["size"], r["median_ms"], r["p90_ms"], r["fps"],
                                   r["peak_mem_mb"], r["gmacs"], r["gmac_per_s"], r["floor_ms"], r["ratio_to_floor"])
                                  for r in rows])
    r0 = rows[0]
    machine = r0["machine"]
    load = " -> ".join("unknown" if v is None else f"{v[0]:.2f}" for v in (machine["loadavg_start"],
                                                                         machine["loadavg_end"]))
    lines = [table, "",
             f"{machine['cpu']} ({' '.join(machine['cpu_flags']) or 'no AVX2 / AVX-512 / AMX flags'}), "
             f"{r0['threads']} threads, {r0['device']}; 1-minute load average {load} from start to end "
             "(other processes slow every number down)",
             f"floor = MACs / measured matmul throughput {r0['matmul_gmac_per_s']:.1f} GMAC/s; "
             f"peak MB = {r0['peak_mem_method']}; model weights: {WEIGHTS_NOTE}"]
    for r in rows:
        ratios = [f"{r[f'speed_vs_{ref}']:.2f}x {ref} f32" for ref in registry.bench_references()
                  if f"speed_vs_{ref}" in r]
        if ratios:
            lines.append(f"{r['backend']} {r['precision']} at {r['size']}: {', '.join(ratios)} (speed, same run)")
    exponents = {f"{r['backend']} {r['precision']}": r["latency_exponent"] for r in rows if "latency_exponent" in r}
    lines += [f"{b}: latency ~ pixels^{k:.2f} (least squares in log-log)" for b, k in exponents.items()]
    if machine["load_warning"]:
        lines.append(f"WARNING: measured under load: {machine['load_warning']}")
    return "\n".join(lines)


@click.command("bench")
@click.option("--variant", type=click.Choice(["base", "ir"]), default="base", show_default=True)
@click.option("--iters", type=int, default=None, help="IR iterations (ir variant only).")
@click.option("--backend", type=click.Choice([*registry.names(), "all"]), default="all", show_default=True,
              help="; ".join(f"{s.name}: {s.summary}" for s in registry.BACKENDS) + "; all: each of them.")
@click.option("--size", type=SizeParam(), default=None, help=f"Image size [default: {format_size(DEFAULT_SIZE)}].")
@click.option("--sizes", type=SizeParam(many=True), default=None,
              help="Several sizes, e.g. 256x512,384x1248: also fits latency ~ pixels^k.")
@precision_option("Compute precision (fp32 / fp16 accepted); auto times OpenVINO in f32 (its auto) and "
                  "in bf16 where native (opt-in), the others in f32.")
@click.option("--warmup", type=int, default=3, show_default=True, help="Untimed runs before timing.")
@click.option("--runs", type=int, default=20, show_default=True, help="Timed runs.")
@click.option("--threads", type=int, default=None, help="CPU threads [default: torch's default].")
@device_option()
@click.option("--json", "json_out", type=click.Path(dir_okay=False), default=None, help="Write the rows as JSON.")
@click.option("--baseline", type=click.Choice(["sgbm"]), default=None, help="Also time OpenCV StereoSGBM.")
@click.option("--plot", type=click.Path(dir_okay=False), default=None, help="Latency vs pixels plot (PNG).")
@click.option("--strict", is_flag=True, help=f"Refuse to start when the 1-minute load average is above {QUIET_LOAD} "
              "(without it a loaded machine is measured with a warning, and each row records the load).")
@click.option("--allow-load", is_flag=True, hidden=True,
              help="Measuring on a loaded machine is the default now; accepted, with a note, for older scripts.")
def command(variant: str, iters: int | None, backend: str, size: tuple[int, int] | None,
            sizes: tuple[tuple[int, int], ...] | None, precision: str, warmup: int, runs: int, threads: int | None,
            device: str, json_out: str | None, baseline: str | None, plot: str | None, strict: bool,
            allow_load: bool) -> None:
    """Time the network (random weights) per backend: median/p90 latency, FPS, peak memory, GMAC/s
    and the ratio to this machine's matmul compute floor. On a busy machine (1-minute load average
    above 0.5) it measures with a loud warning and records the load; --strict refuses instead."""
    if size is not None and sizes is not None:
        raise click.ClickException("pass either --size or --sizes, not both")
    if plot is not None:
        _require_matplotlib()
    if allow_load:
        if strict:
            raise click.UsageError("--allow-load and --strict contradict each other; drop --allow-load")
        click.echo("note: --allow-load is the default now (a loaded machine is measured with a warning); drop it",
                   err=True)
    check_output_file(json_out, "--json")
    check_output_file(plot, "--plot")
    cfg = BenchConfig(variant=variant, iters=iters, backends=registry.names() if backend == "all" else (backend,),
                      sizes=sizes or (size or DEFAULT_SIZE,), warmup=warmup, runs=runs, threads=threads,
                      device=device, baseline_sgbm=baseline == "sgbm", precision=precision,
                      strict=strict)
    try:
        rows = run_bench(cfg, log=lambda msg: click.echo(msg, err=True))
    except BenchError as e:
        raise click.ClickException(str(e)) from None
    click.echo(_report(rows))
    if json_out is not None:
        write_json(json_out, rows)
        click.echo(f"wrote {json_out}")
    if plot is not None:
        click.echo(f"wrote {plot_latency(rows, Path(plot))}")
