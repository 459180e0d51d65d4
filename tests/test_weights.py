"""litematch_sdk.weights: checkpoint format, manifest, cache and safe loading (downloads: test_weights_download.py)."""
from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
import torch.nn as nn

from helpers import released, tiny_model, weights_fixtures
from litematch_sdk.core.config import LiteMatchConfig
from litematch_sdk.weights import (
    FORMAT,
    ChecksumError,
    UnsafeCheckpointError,
    WeightsError,
    add_entry,
    cache_path,
    entry_errors,
    fetch,
    find_entry,
    list_entries,
    load_model,
    read_checkpoint,
    resolve,
    save_checkpoint,
    schema_errors,
    sha256_file,
    shipped_dir,
)
from litematch_sdk.weights.checkpoint import strip_wrappers
from litematch_sdk.weights.manifest import load_schema

REPO = Path(__file__).resolve().parents[1]

def tiny_pair() -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(1)
    return torch.rand(1, 3, 32, 64, generator=g) * 255, torch.rand(1, 3, 32, 64, generator=g) * 255


def outputs(model: nn.Module) -> torch.Tensor:
    with torch.no_grad():
        return model(*tiny_pair())


env, base_ckpt = weights_fixtures()      # the sandboxed manifest and home (autouse), the tiny base checkpoint


# --------------------------------------------------------------------------- checkpoint format

def test_round_trip_full_precision_gives_identical_outputs(env: SimpleNamespace) -> None:
    model = tiny_model("base")
    path = save_checkpoint(env.tmp / "full.pt", model, half=False)
    loaded, info = load_model(path)
    assert torch.equal(outputs(loaded), outputs(model))
    assert not loaded.training
    assert (info.name, info.variant, info.iters, info.path, info.random_init, info.entry) == \
        (str(path), "base", None, path, False, None)
    assert info.sha256 == sha256_file(path)
    assert json.loads(json.dumps(info.to_dict()))["path"] == str(path)


def test_fp16_storage_is_cast_back_to_float32(env: SimpleNamespace) -> None:
    model = tiny_model("base")
    half = save_checkpoint(env.tmp / "half.pt", model)
    full = save_checkpoint(env.tmp / "full.pt", model, half=False)
    raw = torch.load(half, map_location="cpu", weights_only=True)
    assert {v.dtype for v in raw["state_dict"].values()} == {torch.float16}
    assert half.stat().st_size < 0.6 * full.stat().st_size
    ckpt = read_checkpoint(half)
    for k, v in model.state_dict().items():
        assert ckpt.state_dict[k].dtype == torch.float32
        assert torch.equal(ckpt.state_dict[k], v.half().float()), k


def test_checkpoint_layout_is_plain_data(env: SimpleNamespace) -> None:
    model = tiny_model("ir")
    path = save_checkpoint(env.tmp / "sub" / "ir.pt", model, meta={"stage": 2, "notes": ("a", 1)})
    raw = torch.load(path, map_location="cpu", weights_only=True)
    assert sorted(raw) == ["config", "format", "meta", "state_dict"] and raw["format"] == FORMAT
    assert LiteMatchConfig.from_dict(raw["config"]) == model.cfg
    assert raw["meta"]["stage"] == 2 and raw["meta"]["notes"] == ["a", 1]
    assert {"sdk_version", "created"} <= set(raw["meta"])
    assert sorted(p.name for p in path.parent.iterdir()) == ["ir.pt"]          # no temp file left


def test_save_unwraps_dataparallel_and_refuses_other_modules(env: SimpleNamespace) -> None:
    model = tiny_model("base")
    path = save_checkpoint(env.tmp / "dp.pt", nn.DataParallel(model), half=False)
    assert read_checkpoint(path).state_dict.keys() == model.state_dict().keys()
    with pytest.raises(TypeError, match="needs a LiteMatch model, got Linear"):
        save_checkpoint(env.tmp / "lin.pt", nn.Linear(2, 2))
    with pytest.raises(WeightsError, match="meta must be JSON-like"):
        save_checkpoint(env.tmp / "bad.pt", model, meta={"when": object()})
    assert not (env.tmp / "bad.pt").exists() and not (env.tmp / "lin.pt").exists()


@pytest.mark.parametrize("damage", ["truncate", "junk", "empty"])
def test_damaged_file_names_the_file(base_ckpt: Path, damage: str) -> None:
    data = base_ckpt.read_bytes()
    base_ckpt.write_bytes({"truncate": data[: len(data) // 2], "junk": b"not a checkpoint", "empty": b""}[damage])
    with pytest.raises(WeightsError, match="truncated or corrupt, or not a LiteMatch checkpoint") as e:
        read_checkpoint(base_ckpt)
    assert str(base_ckpt) in str(e.value)


def test_missing_or_wrong_format_is_explained(env: SimpleNamespace) -> None:
    sd = tiny_model("base").state_dict()
    cases = {"bare": (sd, "bare state_dict without a config"),
             "nokey": ({"state_dict": sd}, "no 'format' key in a dict with keys \\['state_dict'\\]"),
             "future": ({"format": "litematch-checkpoint/9", "state_dict": sd}, "upgrade litematch-sdk"),
             "noconfig": ({"format": FORMAT, "state_dict": sd}, "has no model config dict")}
    for name, (obj, message) in cases.items():
        torch.save(obj, env.tmp / f"{name}.pt")
        with pytest.raises(WeightsError, match=message):
            read_checkpoint(env.tmp / f"{name}.pt")
    with pytest.raises(WeightsError, match="checkpoint file not found"):
        read_checkpoint(env.tmp / "absent.pt")


class _Payload:
    """Pickles as a call to Path.touch(marker): runs on any unpickler that executes code."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return Path.touch, (self.marker,)


def test_malicious_pickle_is_refused_without_running(base_ckpt: Path, env: SimpleNamespace) -> None:
    marker = env.tmp / "pwned"
    raw = torch.load(base_ckpt, weights_only=True)
    raw["meta"]["x"] = _Payload(marker)
    evil = env.tmp / "evil.pt"
    torch.save(raw, evil)
    for load in (read_checkpoint, load_model):
        with pytest.raises(UnsafeCheckpointError, match="refusing to load .*evil.pt.*pickled Python objects"):
            load(evil)
    assert not marker.exists()
    torch.load(evil, weights_only=False)                     # the payload is real: unsafe loading runs it
    assert marker.exists()


# --------------------------------------------------------------------------- loading

def _resave(src: Path, dest: Path, edit) -> Path:
    raw = torch.load(src, weights_only=True)
    edit(raw["state_dict"])
    torch.save(raw, dest)
    return dest


def test_strict_key_check_lists_missing_unexpected_and_misshaped(base_ckpt: Path, env: SimpleNamespace) -> None:
    def edit(sd: dict) -> None:
        del sd["e1.stem.down1.weight"]
        sd["extra.weight"] = torch.zeros(1)
        sd["e1.stem.out.bias"] = torch.zeros(3)

    bad = _resave(base_ckpt, env.tmp / "bad.pt", edit)
    with pytest.raises(WeightsError) as e:
        load_model(bad)
    msg = str(e.value)
    assert "1 missing keys: e1.stem.down1.weight" in msg and "1 unexpected keys: extra.weight" in msg
    assert "e1.stem.out.bias (3,) vs (16,)" in msg and str(bad) in msg


def test_module_prefix_is_stripped_before_loading(base_ckpt: Path, env: SimpleNamespace) -> None:
    def edit(sd: dict) -> None:
        for k in list(sd):
            sd[f"module.model.{k}"] = sd.pop(k)

    wrapped = _resave(base_ckpt, env.tmp / "wrapped.pt", edit)
    model, _ = load_model(wrapped)
    reference, _ = load_model(base_ckpt)
    assert torch.equal(outputs(model), outputs(reference))
    assert strip_wrappers({"module.a": 1, "b": 2}) == {"module.a": 1, "b": 2}    # not shared: kept


def test_variant_and_iters_checks(base_ckpt: Path, env: SimpleNamespace) -> None:
    with pytest.raises(WeightsError, match="is a 'base' model but variant='ir' was requested"):
        load_model(base_ckpt, variant="ir")
    with pytest.raises(WeightsError, match="applies only to the 'ir' variant"):
        load_model(base_ckpt, iters=3)
    ir = save_checkpoint(env.tmp / "ir.pt", tiny_model("ir"))
    model, info = load_model(ir, variant="ir", iters=5)
    assert model.cfg.ir_iters == 5 and info.iters == 5
    with pytest.raises(WeightsError, match="iters must be >= 1"):
        load_model(ir, iters=0)


def test_random_init_is_explicit_and_recorded(base_ckpt: Path) -> None:
    model, info = load_model("base", random_init=True)
    assert model.cfg == LiteMatchConfig(variant="base")
    assert (info.random_init, info.path, info.sha256, info.variant) == (True, None, None, "base")
    entry = released(base_ckpt, "tiny")                   # its file is not on this machine
    model, info = load_model("tiny", random_init=True)
    assert model.cfg == tiny_model("base").cfg and info.entry == entry and info.random_init
    with pytest.raises(WeightsError, match="not on this machine"):
        load_model("tiny")                                # never random weights silently


def test_random_init_is_the_same_model_each_time_and_leaves_the_callers_rng_alone(base_ckpt: Path) -> None:
    released(base_ckpt, "tiny")
    torch.manual_seed(123)
    state = torch.random.get_rng_state()
    first, second = (load_model("tiny", random_init=True)[0] for _ in range(2))
    assert torch.equal(torch.random.get_rng_state(), state)
    assert torch.equal(outputs(first), outputs(second))     # a demo or test on random weights is reproducible


def test_missing_checkpoint_and_unknown_name_are_errors(base_ckpt: Path) -> None:
    with pytest.raises(WeightsError, match="unknown checkpoint 'tiny': no checkpoints are registered"):
        load_model("tiny")
    with pytest.raises(WeightsError, match="checkpoint file not found: .*nope.pt"):
        load_model("nope.pt")
    released(base_ckpt, "tiny-a", aliases=("base", "small"))
    add_entry(base_ckpt, name="tiny-b", variant="base")
    with pytest.raises(WeightsError, match=r"unknown checkpoint 'tiny'; valid names: "
                                           r"tiny-a \(aliases: base, small\), tiny-b; or pass the path"):
        find_entry("tiny")
    assert find_entry("small")["name"] == "tiny-a"


# --------------------------------------------------------------------------- manifest, cache, checksums

def test_add_entry_registers_a_user_checkpoint(base_ckpt: Path, env: SimpleNamespace) -> None:
    dest = add_entry(base_ckpt, name="mine", variant="base", aliases=("m",))
    assert dest == env.home / "manifest" / "mine.json"
    entry = json.loads(dest.read_text())
    assert entry_errors(entry, "mine") == []
    assert (entry["size_bytes"], entry["sha256"]) == (base_ckpt.stat().st_size, sha256_file(base_ckpt))
    assert entry["provenance"] == {"data": None, "steps": 10, "hardware": None, "command": None}
    assert entry["default_iters"] is None and LiteMatchConfig.from_dict(entry["config"]).feat_dim == 16
    assert entry["params"] == sum(p.numel() for p in tiny_model().parameters())   # `weights list` needs no torch
    assert entry_errors({k: v for k, v in entry.items() if k != "params"}, "mine") == []   # older entries: optional
    assert list_entries() == [entry]
    assert resolve("m") == env.home / "weights" / "mine.pt"                      # stored by name, not base name
    assert resolve("m").read_bytes() == base_ckpt.read_bytes()
    model, info = load_model("mine")
    assert (info.name, info.sha256, info.entry) == ("mine", entry["sha256"], entry)
    with pytest.raises(WeightsError, match="already exists; pass replace=True"):
        add_entry(base_ckpt, name="mine", variant="base")
    add_entry(base_ckpt, name="mine", variant="base", aliases=("m",), replace=True)
    with pytest.raises(WeightsError, match=r"name\(s\) \['m'\] already used by"):
        add_entry(base_ckpt, name="other", variant="base", aliases=("m",))
    with pytest.raises(WeightsError, match="holds a 'base' checkpoint, not 'ir'"):
        add_entry(base_ckpt, name="ir", variant="ir")


def test_two_runs_last_pt_are_stored_by_name_never_by_base_name(env: SimpleNamespace) -> None:
    # Regression: `weights add runs/ftb/last.pt --name b` failed because another run's last.pt sat in the cache
    run_a = save_checkpoint(env.tmp / "runs" / "fta" / "last.pt", tiny_model("base"))
    run_b = save_checkpoint(env.tmp / "runs" / "ftb" / "last.pt", tiny_model("base", seed=1))
    assert sha256_file(run_a) != sha256_file(run_b)
    add_entry(run_a, name="a", variant="base")
    add_entry(run_b, name="b", variant="base")
    assert [(e["name"], e["file"]) for e in list_entries()] == [("a", "a.pt"), ("b", "b.pt")]
    for name, src in (("a", run_a), ("b", run_b)):
        assert resolve(name) == env.home / "weights" / f"{name}.pt" and resolve(name).read_bytes() == src.read_bytes()
        assert load_model(name)[1].sha256 == sha256_file(src)
    with pytest.raises(WeightsError, match="already exists; pass replace=True"):
        add_entry(run_a, name="b", variant="base")
    add_entry(run_a, name="b", variant="base", replace=True)            # --force: b is now run a's weights
    assert resolve("b").read_bytes() == run_a.read_bytes() and resolve("a").read_bytes() == run_a.read_bytes()


def test_add_entry_refuses_a_legacy_entry_s_file_name_and_a_foreign_cached_file(env: SimpleNamespace) -> None:
    old = save_checkpoint(env.tmp / "x" / "last.pt", tiny_model("base"))
    add_entry(old, name="old", variant="base")
    legacy = env.home / "manifest" / "old.json"                   # as registered before: by the file's base name
    entry = json.loads(legacy.read_text())
    (env.home / "weights" / "old.pt").rename(env.home / "weights" / "last.pt")
    legacy.write_text(json.dumps({**entry, "file": "last.pt"}))
    assert resolve("old").name == "last.pt"                            # old entries still resolve
    new = save_checkpoint(env.tmp / "y" / "last.pt", tiny_model("base", seed=1))
    with pytest.raises(WeightsError, match="keeps another checkpoint as 'last.pt'; choose another name"):
        add_entry(new, name="last", variant="base")                   # would be stored as last.pt: refused
    add_entry(new, name="new", variant="base")
    assert resolve("new").read_bytes() == new.read_bytes() and resolve("old").read_bytes() == old.read_bytes()
    (env.home / "weights" / "other.pt").write_bytes(b"someone else's file")
    with pytest.raises(WeightsError, match="a different file named 'other.pt' is already at .*--force"):
        add_entry(new, name="other", variant="base")
    assert [e["name"] for e in list_entries()] == ["new", "old"]


def test_entry_config_must_match_the_checkpoint(base_ckpt: Path) -> None:
    dest = add_entry(base_ckpt, name="mine", variant="base")
    entry = json.loads(dest.read_text())
    entry["config"]["max_disp"] = 128
    dest.write_text(json.dumps(entry))
    with pytest.raises(WeightsError, match="carries a config different from its manifest entry 'mine'"):
        load_model("mine")


def test_ir_entry_default_iters_applies(env: SimpleNamespace) -> None:
    add_entry(save_checkpoint(env.tmp / "ir.pt", tiny_model("ir")), name="tiny-ir", variant="ir")
    assert find_entry("tiny-ir")["default_iters"] == 2
    _, info = load_model("tiny-ir")
    assert info.iters == 2 and info.variant == "ir"


@pytest.mark.parametrize("damage", ["flip", "truncate"])
def test_tampered_cache_file_is_rejected_with_the_fix(base_ckpt: Path, damage: str) -> None:
    add_entry(base_ckpt, name="mine", variant="base")
    entry = find_entry("mine")
    cached = cache_path(entry)
    data = bytearray(cached.read_bytes())
    if damage == "flip":
        data[len(data) // 2] ^= 1
    else:
        del data[-100:]
    cached.write_bytes(bytes(data))
    with pytest.raises(ChecksumError) as e:
        load_model("mine")
    msg = str(e.value)
    assert str(cached) in msg and entry["sha256"] in msg and "litematch weights fetch mine" in msg
    if damage == "flip":
        assert f"got {sha256_file(cached)}" in msg
    else:
        assert f"has {len(data)} bytes" in msg and "truncated" in msg


def test_shipped_file_is_found_first_and_verified(base_ckpt: Path, env: SimpleNamespace) -> None:
    entry = released(base_ckpt, "tiny")
    shipped = env.shipped / "files" / entry["file"]
    shipped.parent.mkdir()
    shipped.write_bytes(base_ckpt.read_bytes()[:-1] + b"x")
    with pytest.raises(ChecksumError, match="reinstall litematch-sdk"):
        resolve("tiny")
    shipped.write_bytes(base_ckpt.read_bytes())
    assert resolve("tiny") == shipped


SCHEMA_CASES = {
    "missing key": (lambda e: e.pop("sha256"), "$: missing key 'sha256'"),
    "extra key": (lambda e: e.update(colour="red"), "$: unexpected key 'colour'"),
    "type": (lambda e: e.update(size_bytes="12"), "$.size_bytes: expected integer, got string"),
    "bool is no integer": (lambda e: e.update(size_bytes=True), "$.size_bytes: expected integer, got boolean"),
    "pattern": (lambda e: e.update(sha256="ABC"), "$.sha256: 'ABC' does not match"),
    "enum": (lambda e: e.update(variant="huge"), "$.variant: 'huge' is not one of ['base', 'ir']"),
    "minimum": (lambda e: e.update(size_bytes=0), "$.size_bytes: 0 is below the minimum 1"),
    "const": (lambda e: e.update(format="x"), "$.format: must be 'litematch-checkpoint/1'"),
    "url": (lambda e: e.update(urls=["ftp://x"]), "$.urls[0]: 'ftp://x' does not match"),
    "metric command": (lambda e: e.update(metrics={"kitti": {"epe": 1.0}}), "$.metrics.kitti: missing key 'command'"),
    "metric value": (lambda e: e.update(metrics={"kitti": {"epe": "low", "command": "c"}}),
                     "$.metrics.kitti.epe: expected number, got string"),
    "provenance": (lambda e: e["provenance"].pop("hardware"), "$.provenance: missing key 'hardware'"),
    "iters of base": (lambda e: e.update(default_iters=4), "$.default_iters must be null for the base variant"),
    "config variant": (lambda e: e.update(variant="ir", default_iters=4),
                       "$.config is for variant 'base' but $.variant is 'ir'"),
    "config key": (lambda e: e["config"].update(width=3), "$.config: unknown LiteMatch config keys ['width']"),
    "name vs file": (lambda e: e.update(name="other"), "$.name 'other' must equal the JSON file's name 'mine'"),
}


@pytest.mark.parametrize("case", SCHEMA_CASES)
def test_entry_validation_reports_each_problem(base_ckpt: Path, case: str) -> None:
    entry = json.loads(add_entry(base_ckpt, name="mine", variant="base").read_text())
    entry["metrics"] = {"sceneflow": {"epe": 0.9, "d1": 3.5, "command": "litematch eval --data sceneflow"}}
    assert entry_errors(entry, "mine") == []
    mutate, message = SCHEMA_CASES[case]
    mutate(entry)
    assert any(e.startswith(message) for e in entry_errors(entry, "mine")), entry_errors(entry, "mine")


def test_validator_refuses_unsupported_schema_keywords() -> None:
    with pytest.raises(ValueError, match=r"unsupported keywords \['oneOf'\]"):
        schema_errors(1, {"oneOf": []})


def test_invalid_and_duplicate_manifest_files_are_named(base_ckpt: Path, env: SimpleNamespace) -> None:
    entry_file = add_entry(base_ckpt, name="mine", variant="base", manifest_dir=env.shipped)
    user = env.home / "manifest"
    user.mkdir(parents=True)
    (user / "mine.json").write_text(entry_file.read_text())
    with pytest.raises(WeightsError, match="'mine' is defined by both .*shipped/mine.json and .*manifest/mine.json"):
        list_entries()
    (user / "mine.json").write_text("{not json")
    with pytest.raises(WeightsError, match="manifest file .*manifest/mine.json is not readable JSON"):
        list_entries()


def test_every_shipped_manifest_file_is_valid(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("LITEMATCH_MANIFEST_DIR")
    shipped = shipped_dir()
    assert shipped.resolve() == (REPO / "weights_manifest").resolve()
    assert (shipped / "schema.json").is_file() and (shipped / "README.md").is_file()
    for path in sorted(shipped.glob("*.json")):
        if path.name == "schema.json":
            continue
        entry = json.loads(path.read_text())
        assert entry_errors(entry, path.stem) == [], path
        local = shipped / "files" / entry["file"]
        if local.is_file():
            fetch.verify_file(local, entry)
    assert schema_errors(load_schema(), {"type": "object"}) == []


def test_pyproject_ships_every_subpackage_and_the_manifest() -> None:
    tomllib = pytest.importorskip("tomllib")
    setup = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    on_disk = {".".join(p.parent.relative_to(REPO).parts) for p in (REPO / "litematch_sdk").rglob("__init__.py")}
    assert set(setup["packages"]) == on_disk | {"litematch_sdk.weights_manifest"}, \
        "list every subpackage in [tool.setuptools] packages of pyproject.toml, or wheels will lack it"
    assert setup["package-dir"]["litematch_sdk.weights_manifest"] == "weights_manifest"
    assert "*.json" in setup["package-data"]["litematch_sdk.weights_manifest"]
    assert "maps/*.yaml" in setup["package-data"]["litematch_sdk.weights_manifest"], "the weight maps must ship"


def test_shipped_entries_record_their_parameter_count() -> None:
    from litematch_sdk.weights.manifest import param_count

    for path in sorted((REPO / "weights_manifest").glob("litematch-*.json")):
        entry = json.loads(path.read_text())
        assert entry["params"] == param_count(LiteMatchConfig.from_dict(entry["config"])), path
