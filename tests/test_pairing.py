"""Pair lists for batches: CSV / JSONL manifests, output names, and the errors for bad ones."""
from __future__ import annotations

from pathlib import Path

import pytest

from litematch_sdk.io.pairing import Pair, PairingError, check_names, read_manifest


def test_csv_and_jsonl_manifests_resolve_paths_next_to_the_manifest(tmp_path: Path) -> None:
    (tmp_path / "m.csv").write_text("left,right,name\nl/a.png,r/a.png,\nl/b.png,/abs/b.png,bee\n")
    (tmp_path / "m.jsonl").write_text('{"left": "l/a.png", "right": "r/a.png"}\n\n'
                                      '{"left": "l/b.png", "right": "/abs/b.png", "name": "bee"}\n')
    want = [Pair(tmp_path / "l/a.png", tmp_path / "r/a.png", "a"),
            Pair(tmp_path / "l/b.png", Path("/abs/b.png"), "bee")]
    assert read_manifest(tmp_path / "m.csv") == want
    assert read_manifest(tmp_path / "m.jsonl") == want


@pytest.mark.parametrize("name, text, message", [
    ("m.csv", "l,r\na.png,b.png\n", "must be a header naming the columns left,right"),
    ("m.csv", "left,right\na.png,\n", "m.csv line 2: both left and right must be non-empty"),
    ("m.jsonl", '{"left": "a.png", "right": "b.png"}\n{"left": "a.png"\n', "m.jsonl line 2 is not JSON"),
    ("m.jsonl", '["a.png", "b.png"]\n', "line 1 is a list, not a JSON object"),
    ("m.csv", "left,right\n", "lists no pairs"),
    ("m.txt", "", "unsupported extension '.txt'; use .csv or .jsonl"),
])
def test_bad_manifests_name_the_problem(tmp_path: Path, name: str, text: str, message: str) -> None:
    (tmp_path / name).write_text(text)
    with pytest.raises(PairingError, match=message):
        read_manifest(tmp_path / name)


def test_missing_manifest(tmp_path: Path) -> None:
    with pytest.raises(PairingError, match="manifest not found"):
        read_manifest(tmp_path / "nope.csv")


@pytest.mark.parametrize("names, message", [
    (["a", "b", "a"], "several pairs are named a"),
    (["../escape"], "not a plain file name"),
    ([".hidden"], "not a plain file name"),
])
def test_output_names_must_be_plain_and_unique(names: list[str], message: str) -> None:
    with pytest.raises(PairingError, match=message):
        check_names([Pair(Path("l.png"), Path("r.png"), n) for n in names], Path("out"))
