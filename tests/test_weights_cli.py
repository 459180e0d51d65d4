"""`litematch weights list/verify/fetch/add` through click's CliRunner."""
from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import pytest
from click.testing import CliRunner, Result

from helpers import released, tiny_model, weights_fixtures
from litematch_sdk.cli import main
from litematch_sdk.weights import add_entry, cache_path, find_entry, save_checkpoint, sha256_file

env, base_ckpt = weights_fixtures()      # the sandboxed manifest and home (autouse), the tiny base checkpoint


def run(*args: str) -> Result:
    return CliRunner().invoke(main, ["weights", *args])


def failed(result: Result, message: str) -> bool:
    """A user error: exit code 1, the message, and no traceback."""
    return result.exit_code == 1 and isinstance(result.exception, SystemExit) and message in result.output


def test_list_shows_entries_as_table_and_json(base_ckpt: Path) -> None:
    assert "no checkpoints registered" in run("list").output
    entry = released(base_ckpt, "tiny", aliases=("base",))
    mine = base_ckpt.with_name("mine.pt")
    mine.write_bytes(base_ckpt.read_bytes())
    add_entry(mine, name="mine", variant="base", manifest_dir=base_ckpt.parent / "shipped",
              metrics={"sceneflow": {"epe": 1.25, "command": "litematch eval sceneflow"}})
    manifest = base_ckpt.parent / "shipped" / "mine.json"                 # a released entry links its model card
    manifest.write_text(json.dumps({**json.loads(manifest.read_text()), "card": "docs/models/mine.md"}))
    result = run("list")
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert lines[0].split() == ["NAME", "ALIASES", "VARIANT", "PARAMS", "SIZE", "SHA256", "PRESENT", "GRAPH",
                                "HISTORY", "CARD", "METRICS"]
    size = f"{entry['size_bytes'] / 1e6:.1f}"
    params = sum(p.numel() for p in tiny_model().parameters())
    shown = f"{params / 1e6:.2f}M"
    assert lines[1].split() == ["mine", "-", "base", shown, size, "MB", entry["sha256"][:12], "yes", "-", "1",
                                "run,", "10", "steps", "docs/models/mine.md", "sceneflow:", "epe=1.25"]     # its card
    assert lines[2].split() == ["tiny", "base", "base", shown, size, "MB", entry["sha256"][:12], "no", "-", "1", "run,",
                                "10", "steps", "-", "-"]
    rows = json.loads(run("list", "--json").output)
    assert [(r["name"], r["params"], r["present"], r.get("card")) for r in rows] == [
        ("mine", params, True, "docs/models/mine.md"), ("tiny", params, False, None)]


def test_verify_reports_ok_missing_and_tampered(base_ckpt: Path) -> None:
    released(base_ckpt, "tiny")
    add_entry(base_ckpt.rename(base_ckpt.with_name("mine.pt")), name="mine", variant="base")
    result = run("verify")
    assert result.exit_code == 0 and "mine: ok" in result.output and "tiny: not present" in result.output
    assert failed(run("verify", "tiny"), "1 of 1 file(s) failed verification")
    cached = cache_path(find_entry("mine"))
    data = bytearray(cached.read_bytes())
    data[-7] ^= 0xFF
    cached.write_bytes(bytes(data))
    result = run("verify")
    assert failed(result, "1 of 2 file(s) failed verification")
    assert f"mine: FAILED: checksum mismatch for {cached}" in result.output and sha256_file(cached) in result.output
    assert failed(run("verify", "nope"), "unknown checkpoint 'nope'; valid names: tiny, mine")


def test_add_registers_and_refuses_a_variant_mismatch(base_ckpt: Path, env: SimpleNamespace) -> None:
    result = run("add", str(base_ckpt), "--name", "mine", "--variant", "base", "--alias", "m",
                 "--url", "https://example.org/tiny-base.pt", "--license", "Apache-2.0")
    dest = env.home / "manifest" / "mine.json"
    assert result.exit_code == 0 and f"registered 'mine': {dest}" in result.output
    entry = json.loads(dest.read_text())
    assert (entry["aliases"], entry["urls"], entry["license"]) == (["m"], ["https://example.org/tiny-base.pt"],
                                                                   "Apache-2.0")
    assert failed(run("add", str(base_ckpt), "--name", "mine", "--variant", "base"), "pass replace=True")
    assert run("add", str(base_ckpt), "--name", "mine", "--variant", "base", "--force").exit_code == 0
    assert failed(run("add", str(base_ckpt), "--name", "x", "--variant", "ir"), "holds a 'base' checkpoint, not 'ir'")
    assert run("add", str(env.tmp / "absent.pt"), "--name", "x", "--variant", "base").exit_code == 2


def test_add_two_runs_last_pt_under_two_names(env: SimpleNamespace) -> None:
    runs = [save_checkpoint(env.tmp / "runs" / run / "last.pt", tiny_model("base", seed=k))
            for k, run in enumerate(("fta", "ftb"))]
    for name, ckpt in zip("ab", runs):
        result = run("add", str(ckpt), "--name", name, "--variant", "base")
        assert result.exit_code == 0, result.output
    for name, ckpt in zip("ab", runs):
        assert cache_path(find_entry(name)) == env.home / "weights" / f"{name}.pt"
        assert sha256_file(cache_path(find_entry(name))) == sha256_file(ckpt)
    assert run("verify").exit_code == 0


def test_fetch_prints_the_verified_path_or_explains(base_ckpt: Path, env: SimpleNamespace,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    entry = released(base_ckpt, "tiny", urls=("https://example.org/tiny-base.pt",))
    monkeypatch.setenv("LITEMATCH_OFFLINE", "1")
    assert failed(run("fetch", "tiny"), f"put the file at {cache_path(entry)} (sha256 {entry['sha256']}")
    save_checkpoint(cache_path(entry), tiny_model("base", seed=1))       # the wrong file in the cache
    assert failed(run("fetch", "tiny"), "altered")                     # size or sha256 differs, by the file's size
    cache_path(entry).write_bytes(base_ckpt.read_bytes())
    result = run("fetch", "tiny")
    assert result.exit_code == 0 and result.output.strip() == str(cache_path(entry))


def test_add_records_trainer_provenance_and_eval_metrics(base_ckpt: Path) -> None:
    from litematch_sdk.training.train import TrainConfig, train

    tmp = base_ckpt.parent
    ckpt = train(TrainConfig(stage=1, steps=1, batch=1, crop=(64, 96), val_pairs=1, init=str(base_ckpt),
                             out=str(tmp / "run"), seed=3), log=lambda s: None)
    report = tmp / "eval.json"
    r = CliRunner().invoke(main, ["eval", "--dataset", "synthetic", "--pairs", "1", "--size", "64x96", "--model",
                                  str(ckpt), "--backend", "torch", "--baseline", "sgbm", "--json", str(report)])
    assert r.exit_code == 0, r.output
    result = run("add", str(ckpt), "--name", "trained", "--variant", "base", "--metrics", str(report),
                 "--manifest-dir", str(tmp / "release"))
    assert result.exit_code == 0, result.output
    entry = json.loads((tmp / "release" / "trained.json").read_text())
    prov = entry["provenance"]
    assert prov["steps"] == 1 and prov["hardware"].startswith("cpu: ") and prov["data"].startswith("procedural")
    assert prov["command"].startswith("litematch train --stage 1 --variant base --data synthetic --init ")
    assert "--seed 3" in prov["command"]
    assert prov["init"]["steps"] == 10                               # the --init checkpoint's own record
    evaluated = json.loads(report.read_text())
    metrics = entry["metrics"]["synthetic-1x64x96"]
    assert metrics["command"] == evaluated["command"]
    model_all = evaluated["results"]["model"]["aggregate"]["image"]["all"]
    assert metrics["epe"] == model_all["epe"] and metrics["bad3"] == model_all["bad3"]
    assert metrics["noc_d1"] == evaluated["results"]["model"]["aggregate"]["image"]["noc"]["d1"]
    assert metrics["sgbm_epe"] == evaluated["results"]["sgbm"]["aggregate"]["image"]["all"]["epe"]

    assert failed(run("add", str(base_ckpt), "--name", "other", "--variant", "base", "--metrics", str(report)),
                  "evaluated weights")
    report.write_text(json.dumps({**evaluated, "random_weights": True}))
    assert failed(run("add", str(ckpt), "--name", "other", "--variant", "base", "--metrics", str(report), "--force"),
                  "ran random weights")
    report.write_text("{}")
    assert failed(run("add", str(ckpt), "--name", "other", "--variant", "base", "--metrics", str(report)),
                  "not a `litematch eval --json` report")


def test_list_params_come_from_the_manifest_without_torch(base_ckpt: Path, env: SimpleNamespace,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    dest = add_entry(base_ckpt, name="mine", variant="base")
    old = json.loads(dest.read_text())
    params = old["params"]
    add_entry(base_ckpt.rename(base_ckpt.with_name("older.pt")), name="older", variant="base")
    older = env.home / "manifest" / "older.json"                       # registered before entries recorded params
    older.write_text(json.dumps({k: v for k, v in json.loads(older.read_text()).items() if k != "params"}))
    with_torch = json.loads(run("list", "--json").output)
    assert [(r["name"], r["params"]) for r in with_torch] == [("mine", params), ("older", params)]
    monkeypatch.setitem(sys.modules, "torch", None)                    # a light install: torch cannot be imported
    rows = {line.split()[0]: line.split()[3] for line in run("list").output.splitlines()[1:]}
    assert rows == {"mine": f"{params / 1e6:.2f}M", "older": "-"}
