"""`litematch infer ... --ray`: a batch on a Ray cluster, with one progress bar and a summary."""
from __future__ import annotations

import sys
import warnings
from typing import Any

import click

from ..io.pairing import Pair
from ..ray_inference import BatchSpec, DistributedError, MatcherSpec, RayExposedWarning, RayMissingError, infer_pairs


def run_on_ray(pairs: list[Pair], unpaired: list[str], batch: BatchSpec, *, address: str, workers: int,
               cpus_per_worker: int, random_weights: bool, matcher: MatcherSpec) -> None:
    """Run the batch on Ray (`batch` and `matcher` carry every option of single-machine infer to
    the workers); exit 1 when a pair failed or an image had no partner."""
    if random_weights:
        raise click.ClickException("--random-weights cannot run on Ray: every worker would draw different "
                                   "random weights; save one model (litematch_sdk.weights.save_checkpoint) "
                                   "and pass it with --model")
    for msg in unpaired:
        click.echo(f"failed: {msg}", err=True)
    with click.progressbar(length=len(pairs), label=f"infer (ray, {workers} workers)", file=sys.stderr) as bar:
        def on_result(record: dict[str, Any]) -> None:
            bar.update(1)
            if record["status"] == "failed":
                click.echo(f"\nfailed: {record['left']} / {record['right']}: {record['error']}", err=True)
        try:
            with warnings.catch_warnings():
                show = warnings.showwarning
                warnings.simplefilter("always", RayExposedWarning)
                warnings.showwarning = lambda message, category, *a, **kw: (
                    click.echo(f"\nwarning: {message}", err=True) if issubclass(category, RayExposedWarning)
                    else show(message, category, *a, **kw))
                s = infer_pairs(pairs, batch, matcher, workers=workers,
                                cpus_per_worker=cpus_per_worker, address=address, on_result=on_result)
        except (RayMissingError, DistributedError, ValueError, OSError) as e:
            raise click.ClickException(str(e)) from None
    s.unpaired = unpaired
    total = s.total + len(unpaired)
    click.echo(f"{s.ok} done, {s.failed + len(unpaired)} failed, {s.skipped} already complete, of {total} pairs "
               f"in {s.seconds:.1f} s ({s.pairs_per_second:.2f} pairs/s); results: {s.results}")
    if s.exit_code:
        raise click.ClickException(f"{s.failed + len(unpaired)} of {total} pairs failed")
