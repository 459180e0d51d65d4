"""The page of `litematch serve` in a real headless Chromium: upload the bundled pair, screenshot it.

    apt-get install chromium && pip install playwright      # Debian's browser; playwright drives it
    python scripts/serve_screenshot.py --random-weights   # while no trained weights load
    python scripts/serve_screenshot.py --model base --out docs/serve-page.png

Starts `litematch serve` on a free 127.0.0.1 port, opens ``/`` in Chromium (the system binary,
nothing downloaded), picks examples/data/left.png and right.png in the two file inputs, presses
the button and waits for the disparity, its colour bar and the confidence to show, then saves a
full-page screenshot. Exits 1 if the page logged an error (a script error, a blocked resource:
the page must work with no internet) or showed an error status.
"""
from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from litematch_sdk.serve.spawn import served

ROOT = Path(__file__).resolve().parents[1]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", default="base")
    p.add_argument("--random-weights", action="store_true", help="serve an untrained model")
    p.add_argument("--left", type=Path, default=ROOT / "examples/data/left.png")
    p.add_argument("--right", type=Path, default=ROOT / "examples/data/right.png")
    p.add_argument("--out", type=Path, default=ROOT / "docs/serve-page.png")
    p.add_argument("--chromium", default=shutil.which("chromium") or shutil.which("chromium-browser"),
                   help="the Chromium binary [default: chromium on PATH]")
    p.add_argument("--timeout", type=float, default=300.0, help="seconds to wait for the result")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if not args.chromium:
        raise SystemExit("no Chromium found: apt-get install chromium, or pass --chromium PATH")
    from playwright.sync_api import sync_playwright

    serve_args = ["--model", args.model, "--backend", "torch", "--log-level", "warning"]
    problems: list[str] = []
    with served(serve_args + ["--random-weights"] * args.random_weights, threads=2) as (_, url), \
            sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=args.chromium, args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": 1280, "height": 900})
        page.on("console", lambda m: m.type == "error" and problems.append(f"console: {m.text}"))
        page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
        page.on("requestfailed", lambda r: problems.append(f"request failed: {r.url}"))
        page.goto(url)
        page.wait_for_selector("#model option", state="attached")     # /v1/models answered
        page.set_input_files("#left", str(args.left))
        page.set_input_files("#right", str(args.right))
        page.click("#run")
        page.locator("#status.error, #result:not([hidden])").first.wait_for(timeout=args.timeout * 1e3)
        status = page.text_content("#status")
        if status != "done":
            problems.append(f"the page says: {status}")
        shown = page.evaluate("[...document.querySelectorAll('#result img')].map(i => i.naturalWidth)")
        if not all(shown):
            problems.append(f"an image did not render (natural widths {shown})")
        args.out.parent.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(args.out), full_page=True)
        print(f"wrote {args.out}; facts: {page.text_content('#facts')}")
        browser.close()
    for p in problems:
        print(f"FAILED: {p}", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
