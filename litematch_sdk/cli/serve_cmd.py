"""`litematch serve`: the HTTP API and the page to try it (needs the `serve` extra).

    litematch serve                                   # http://127.0.0.1:8000, the base model
    litematch serve --model base --model ir --workers 2 --queue 8
    litematch serve --rig stereo.yaml                 # also POST /v1/depth for that camera
    LITEMATCH_API_KEY=... litematch serve --host 0.0.0.0
"""
from __future__ import annotations

import click

from .common import USER_ERRORS, backend_option, device_option, messages_to_stderr, precision_option


@click.command("serve")
@click.option("--host", default="127.0.0.1", show_default=True,
              help="Address to bind. Anything but loopback without --api-key prints a warning.")
@click.option("--port", type=click.IntRange(0, 65535), default=8000, show_default=True)
@click.option("--model", "models", multiple=True,
              help="Manifest name, .pt or .onnx; repeat to serve several (the first is the default). [default: base]")
@click.option("--iters", type=click.IntRange(min=1), default=None, help="IR iterations (ir models).")
@click.option("--rig", "rigs", multiple=True, type=click.Path(exists=True, dir_okay=False),
              help="Calibration file of a stereo camera for POST /v1/depth; repeat for several (named by file stem).")
@click.option("--rig-unit", type=click.Choice(["m", "cm", "mm"]), default=None,
              help="Length unit of the rig files' baseline when they do not say. [default: the file's, else m]")
@backend_option()
@precision_option("Compute precision of every model (fp32 / fp16 accepted); auto = f32 on every backend "
                  "(bf16 is opt-in: faster on AMX / AVX512-BF16 CPUs, outside the 0.02 px contract).")
@device_option()
@click.option("--threads", type=click.IntRange(min=1), default=None, help="Intra-op threads of the backend.")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
              help="Predictions run at once (threads sharing the loaded models).")
@click.option("--queue", type=click.IntRange(min=0), default=4, show_default=True,
              help="Requests that may wait for a worker; more get 503 with Retry-After.")
@click.option("--api-key", envvar="LITEMATCH_API_KEY", default=None, show_envvar=True,
              help="Require this key (Authorization: Bearer KEY or X-API-Key) on /v1/* and /metrics.")
@click.option("--allowed-host", "allowed_hosts", multiple=True, metavar="NAME",
              help="Host name clients reach the server by (repeatable; *.example.com and * accepted); other Host "
                   "headers get 400. [default: the loopback names on a loopback bind, else any]")
@click.option("--max-pixels", type=click.IntRange(min=1), default=2_100_000, show_default=True,
              help="Largest network input (padded height x width) after scale / max_side.")
@click.option("--max-image-pixels", type=click.IntRange(min=1), default=16_000_000, show_default=True,
              help="Largest uploaded image (checked from its header, before decoding).")
@click.option("--max-request-pixels", type=click.IntRange(min=1), default=16_000_000, show_default=True,
              help="Largest left + right pixel count of one request (from the headers, before decoding).")
@click.option("--max-body-mb", type=click.FloatRange(min=0, min_open=True), default=32.0, show_default=True,
              help="Largest request body in MiB.")
@click.option("--timeout", type=click.FloatRange(min=0, min_open=True), default=60.0, show_default=True,
              help="Seconds a request may take, upload included.")
@click.option("--header-timeout", type=click.FloatRange(min=0, min_open=True, max=3600), default=10.0,
              show_default=True, help="Seconds a connection may take to send a request's headers.")
@click.option("--max-connections", type=click.IntRange(min=1), default=256, show_default=True,
              help="Connections open at once; one more closes the one waiting longest for its headers (else 503).")
@click.option("--random-weights", is_flag=True, help="Serve an UNTRAINED random model (testing only).")
@click.option("--log-level", type=click.Choice(["critical", "error", "warning", "info", "debug"]),
              default="info", show_default=True)
def command(host: str, port: int, models: tuple[str, ...], iters: int | None, rigs: tuple[str, ...],
            rig_unit: str | None, backend: str, precision: str, device: str,
            threads: int | None, workers: int, queue: int, api_key: str | None, allowed_hosts: tuple[str, ...],
            max_pixels: int,
            max_image_pixels: int, max_request_pixels: int, max_body_mb: float, timeout: float,
            header_timeout: float, max_connections: int, random_weights: bool,
            log_level: str) -> None:
    """Serve disparity (and depth with --rig) over HTTP: a page at /, POST /v1/disparity, /v1/depth,
    GET /v1/models, /healthz, /readyz, /metrics."""
    try:
        from ..serve import ServeSettings, create_app, load_models, load_rigs
        from ..serve.server import exposure_warning, serve
    except ImportError as e:
        raise click.ClickException(str(e)) from None
    try:
        settings = ServeSettings(host=host, port=port, workers=workers, queue=queue, api_key=api_key or None,
                                 allowed_hosts=allowed_hosts,
                                 max_pixels=max_pixels, max_image_pixels=max_image_pixels,
                                 max_request_pixels=max_request_pixels,
                                 max_body_bytes=int(max_body_mb * 2**20), timeout_s=timeout,
                                 header_timeout_s=header_timeout, max_connections=max_connections)
    except ValueError as e:
        raise click.UsageError(str(e)) from None
    warning = exposure_warning(settings)
    if warning:
        click.echo(f"warning: {warning}", err=True)
    with messages_to_stderr():
        try:
            cameras = load_rigs(list(rigs), rig_unit)
            matchers = load_models(list(models) or ["base"], backend=backend, device=device, iters=iters,
                                   threads=threads, random_init=random_weights, precision=precision)
        except USER_ERRORS as e:
            raise click.ClickException(str(e)) from None
        for name, m in matchers.items():
            untrained = "  UNTRAINED random weights" if m.info["random_init"] else ""
            click.echo(f"model {name}: {m.info['variant']} on {m.info['backend']}{untrained}", err=True)
        for name, rig in cameras.items():
            click.echo(f"rig {name}: {rig.source}, baseline {rig.baseline:g} {rig.unit}", err=True)
        click.echo(f"serving on http://{host}:{port}/ ({workers} worker(s), queue {queue})", err=True)
        serve(create_app(matchers, settings, cameras), settings, log_level)
