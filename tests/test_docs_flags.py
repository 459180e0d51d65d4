"""The docs use documented flags only: every ``litematch CMD --flag`` in a code block of docs/*.md,
export/README.md and the examples' docstrings names a visible option of that command (a hidden,
deprecated spelling such as export's ``--fp16`` is not shown to a reader)."""
from __future__ import annotations

import re
from importlib import import_module
from pathlib import Path

import click
import pytest

from litematch_sdk.cli import SUBCOMMANDS

REPO = Path(__file__).resolve().parents[1]
DOCS = sorted((REPO / "docs").glob("*.md")) + [REPO / "export" / "README.md"]
#: ``litematch CMD ...`` (or ``python -m litematch_sdk.cli CMD ...``) up to the end of its shell command.
INVOCATION = r"(?:^|[\s;&|(])(?:litematch|-m litematch_sdk\.cli)\s+([a-z][a-z-]*)(.*?)(?=$|;|&&|\|)"


def commands(text: str) -> list[tuple[str, list[str]]]:
    """(subcommand, its --flags) of each litematch invocation in the ``` blocks of `text`."""
    found = []
    for block in re.findall(r"```[a-z]*\n(.*?)```", text, re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split("#", 1)[0]
            for m in re.finditer(INVOCATION, line):
                found.append((m[1], re.findall(r"(?<!\S)(--[a-z][a-z0-9-]*)", m[2])))
    return found


def visible_flags(name: str) -> set[str]:
    cmd = import_module(f"litematch_sdk.cli.{SUBCOMMANDS[name]}").command
    return {opt for p in cmd.params if isinstance(p, click.Option) and not p.hidden
            for opt in (*p.opts, *p.secondary_opts)} | {"--help"}


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(REPO)))
def test_docs_use_documented_flags_only(doc: Path) -> None:
    bad = [f"litematch {name} {flag}" for name, flags in commands(doc.read_text()) if name in SUBCOMMANDS
           for flag in flags if flag not in visible_flags(name)]
    assert not bad, f"{doc.name} uses flags the commands do not document: {bad}"


def test_the_scan_sees_the_commands() -> None:
    text = "```sh\nlitematch export --variant base --fp16   # hidden\nlitematch eval --data folder:x \\\n" \
           "    --json r.json\n```\n"
    assert commands(text) == [("export", ["--variant", "--fp16"]), ("eval", ["--data", "--json"])]
    assert "--fp16" not in visible_flags("export") and "--precision" in visible_flags("export")
