"""`litematch weights import` / `add` of foreign checkpoints: safe reading, weight maps, strict loading,
and the worked example: a RAFT-Stereo-style checkpoint made here from our own IR head imports through
the shipped map and predicts what the original does on torch, onnxruntime and OpenVINO."""
from __future__ import annotations

import json
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
import yaml
from click.testing import CliRunner

from helpers import TINY, tiny_model, weights_fixtures
from litematch_sdk.cli import main
from litematch_sdk.core.config import LiteMatchConfig
from litematch_sdk.model import build_model
from litematch_sdk.weights import WeightsError, find_entry, list_entries, load_model, sha256_file
from litematch_sdk.weights.importing import convert, import_weights
from litematch_sdk.weights.maps import read_map

env, base_ckpt = weights_fixtures()
REPO = Path(__file__).resolve().parents[1]
RAFT_MAP = REPO / "weights_manifest" / "maps" / "raft-stereo-update-block.yaml"
#: The tiny base with RAFT-Stereo's full-size update block (hidden 128, 4 levels of radius 4): the shipped
#: map is written for that size. Soft-argmax read-out: a random volume's arg-max flips on rounding.
RAFT_ARCH = {**{k: v for k, v in TINY.items() if not k.startswith("ir_")}, "readout": "softargmax", "ir_iters": 2}
SIZE = (64, 128)


def run(*args: str):
    return CliRunner().invoke(main, ["weights", *args])


def pair(seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    return tuple(torch.rand(1, 3, *SIZE, generator=gen) * 255 for _ in range(2))


def predict(model: torch.nn.Module, seed: int = 0) -> np.ndarray:
    with torch.no_grad():
        return model.infer(*pair(seed))[0].numpy()


# --------------------------------------------------------------------------- bare state dicts

@pytest.mark.parametrize("layout", ["bare", "model", "state_dict"])
def test_add_takes_a_bare_or_wrapped_state_dict(env: SimpleNamespace, layout: str) -> None:
    original = tiny_model("base")
    state = {f"module.{k}": v for k, v in original.state_dict().items()}         # DataParallel's names
    file = env.tmp / "sd.pt"
    torch.save(state if layout == "bare" else {layout: state, "epoch": 7}, file)
    (env.tmp / "cfg.json").write_text(json.dumps({**TINY, "readout": "softargmax"}))
    result = run("add", str(file), "--name", "mine", "--variant", "base", "--config", str(env.tmp / "cfg.json"))
    assert result.exit_code == 0, result.output
    model, info = load_model("mine")
    assert all(torch.equal(v, original.state_dict()[k]) for k, v in model.state_dict().items())
    assert model.cfg == original.cfg
    np.testing.assert_array_equal(predict(model), predict(original))
    imported = find_entry("mine")["provenance"]["imported"]
    assert imported == {"file": "sd.pt", "sha256": sha256_file(file), "layout": layout, "map": "identity",
                        "map_sha256": imported["map_sha256"], "tensors": len(state), "ignored": 0}
    assert find_entry("mine")["provenance"]["command"].startswith("litematch weights add ")


def test_a_state_dict_of_the_wrong_size_says_what_does_not_fit(env: SimpleNamespace) -> None:
    file = env.tmp / "sd.pt"
    torch.save(tiny_model("base").state_dict(), file)
    result = run("add", str(file), "--name", "mine", "--variant", "base")          # the paper's size, not TINY
    assert result.exit_code == 1 and "mis-shaped tensor(s): e1.stem" in result.output
    assert "nothing was registered" in result.output and list_entries() == []
    result = run("add", str(file), "--name", "mine", "--variant", "base", "--url", "https://example.org/sd.pt")
    assert result.exit_code == 1 and "--metrics and --url need a LiteMatch checkpoint" in result.output


def test_pickled_code_is_refused_before_anything_runs(env: SimpleNamespace) -> None:
    file = env.tmp / "evil.pt"
    torch.save({"w": torch.zeros(1), "obj": SimpleNamespace(a=1)}, file)
    with pytest.raises(WeightsError, match="pickled Python objects or code .*types.SimpleNamespace"):
        convert(file, "base")


# --------------------------------------------------------------------------- strict maps

def write_map(path: Path, **fields) -> Path:
    path.write_text(yaml.safe_dump({"format": "litematch-map/1", **fields}))
    return path


def test_one_wrong_name_shape_and_unused_tensor_are_named_together(env: SimpleNamespace) -> None:
    sd = tiny_model("base").state_dict()
    sd["head.extra.bias"] = torch.zeros(3)
    file = env.tmp / "foreign.pt"
    torch.save({"model": sd}, file)
    bad = write_map(env.tmp / "bad.yaml", config={**TINY, "readout": "softargmax"},
                    rename=[{"from": r"refine\.disp_head\.conv2\.weight", "to": "refine.disp_head.conv3.weight"}],
                    keep=[r"(e1|e2|fusions|cost_refine|refine)\..*"],
                    transforms=[{"tensor": r"refine\.mask_head\.conv2\.bias",
                                 "ops": [{"op": "slice", "dim": 0, "start": 0, "stop": 10}]}])
    result = run("import", str(file), "--map", str(bad), "--name", "x", "--variant", "base")
    assert result.exit_code == 1
    message = " ".join(result.output.split())
    shape = "x".join(map(str, sd["refine.disp_head.conv2.weight"].shape))
    renamed = "refine.disp_head.conv3.weight (from refine.disp_head.conv2.weight)"
    assert f"mapped name(s) that are no tensor of the model: {renamed} {shape}" in message
    assert "mis-shaped tensor(s): refine.mask_head.conv2.bias: 10 vs the model's 144" in message
    assert "1 unused foreign tensor(s) (no rename, keep or ignore rule): head.extra.bias 3" in message
    assert f"left unfilled: refine.disp_head.conv2.weight {shape}" in message
    assert list_entries() == [] and not (env.home / "weights").exists()


@pytest.mark.parametrize("fields, message", [
    ({"format": "other"}, "format must be 'litematch-map/1'"),
    ({"renames": []}, "unknown key(s) ['renames']"),
    ({"rename": [{"from": "a(", "to": "b"}]}, "rename[0].from 'a(' is not a valid regular expression"),
    ({"rename": [{"from": "a", "to": r"b.\1"}]}, "rename[0].to 'b.\\1' does not fit rename[0].from, which has 0"),
    ({"rename": [{"from": "a"}]}, "rename[0] must be a mapping with exactly 'from'"),
    ({"transforms": [{"tensor": "a", "ops": [{"op": "rotate"}]}]}, "'op' is one of slice, reshape, flip, scale"),
    ({"transforms": [{"tensor": "a", "ops": [{"op": "slice", "dim": 0}]}]}, "(slice) takes dim, start, stop: missing"),
    ({"transforms": [{"tensor": "a", "ops": [{"op": "scale", "factor": 2, "dim": 1}]}]}, "needs both dim and index"),
    ({"config": {"ir_gate": "sometimes"}}, "ir_gate must be one of selective, none, got 'sometimes'"),
    ({"config": {"ir_gates": "none"}}, "unknown LiteMatch config keys ['ir_gates']"),
    ({"variant": "huge"}, "variant must be one of base, ir"),
])
def test_each_way_a_map_can_be_wrong_is_named(env: SimpleNamespace, fields: dict, message: str) -> None:
    raw = {"format": "litematch-map/1", **fields}
    path = env.tmp / "m.yaml"
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(WeightsError, match=re.escape(message)):
        read_map(path)


def test_a_transform_that_matches_nothing_or_fails_is_refused(env: SimpleNamespace, base_ckpt: Path) -> None:
    file = env.tmp / "sd.pt"
    torch.save(tiny_model("base").state_dict(), file)
    m = write_map(env.tmp / "m.yaml", config={**TINY, "readout": "softargmax"}, keep=[".*"],
                  transforms=[{"tensor": "nothing", "ops": [{"op": "flip", "dim": 0}]},
                              {"tensor": r"e1\.stem\.down1\.bias", "ops": [{"op": "reshape", "shape": [5, 5]}]}])
    with pytest.raises(WeightsError) as e:
        convert(file, "base", m)
    assert "transforms[0] tensor 'nothing' matches no mapped tensor" in str(e.value)
    assert "transforms[1].ops[0] (reshape) on e1.stem.down1.bias 8: shape '[5, 5]' is invalid" in str(e.value)


def test_the_shipped_map_is_found_by_name() -> None:
    from litematch_sdk.weights.maps import find_map

    assert find_map("raft-stereo-update-block").read_bytes() == RAFT_MAP.read_bytes()
    with pytest.raises(WeightsError, match="neither a file nor a shipped map; shipped maps: raft-stereo-update-block"):
        find_map("raft")


def test_a_toml_map_reads_as_its_yaml_twin(env: SimpleNamespace) -> None:
    path = env.tmp / "m.toml"
    path.write_text('format = "litematch-map/1"\nkeep = ["e1\\\\..*"]\n[config]\nir_gate = "none"\n\n'
                    '[[rename]]\nfrom = "a\\\\.(w)"\nto = "b.\\\\1"\n')
    m = read_map(path)
    assert m.config == {"ir_gate": "none"} and m.target("a.w") == "b.w" and m.target("e1.x") == "e1.x"
    assert m.target("e2.x") is None and m.sha256 == sha256_file(path)


# --------------------------------------------------------------------------- the worked RAFT-Stereo example

RAFT_NAMES = [(r"ir\.motion\.cost1\.", "update_block.encoder.convc1."),
              (r"ir\.motion\.cost2\.", "update_block.encoder.convc2."),
              (r"ir\.motion\.disp1\.", "update_block.encoder.convf1."),
              (r"ir\.motion\.disp2\.", "update_block.encoder.convf2."),
              (r"ir\.motion\.fuse\.", "update_block.encoder.conv."),
              (r"ir\.gru4\.", "update_block.gru08."), (r"ir\.gru8\.", "update_block.gru16."),
              (r"ir\.gru16\.", "update_block.gru32."), (r"ir\.disp_head\.", "update_block.flow_head."),
              (r"ir\.mask_head\.conv1\.", "update_block.mask.0."), (r"ir\.mask_head\.conv2\.", "update_block.mask.2."),
              (r"ir\.context\.to_context\.", "context_zqr_convs.")]


def raft_original() -> torch.nn.Module:
    """Our IR model with RAFT-Stereo's conventions, its zero-started dD and mask convs made random too."""
    cfg = LiteMatchConfig(variant="ir", **RAFT_ARCH, **read_map(RAFT_MAP).config)
    torch.manual_seed(5)
    model = build_model("ir", config=cfg).eval()
    with torch.no_grad():
        for conv in (model.ir.disp_head.conv2, model.ir.mask_head.conv2):
            conv.weight.normal_(0, 0.02)
            conv.bias.normal_(0, 0.5)
    return model


def raft_state_dict(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    """`model`'s weights as RAFT-Stereo stores its update block: its names, the look-up taps in its order
    (x - d + k), flow_x = -disparity, a 2-row flow head, DataParallel's prefix, and its own encoders."""
    out = {}
    for key, t in model.state_dict().items():
        t = t.clone()
        if key == "ir.motion.cost1.weight":
            t = t.reshape(-1, 4, 9, 1, 1).flip(2).reshape(t.shape)
        elif key == "ir.motion.disp1.weight" or re.fullmatch(r"ir\.gru4\.conv[zrq]\.weight", key):
            t[:, 0 if "motion" in key else 254] *= -1
        elif key.startswith("ir.disp_head.conv2."):
            t = torch.cat([-t, torch.randn_like(t)])            # RAFT's flow_y row: zeroed in stereo, unused
        name = next((re.sub(p, r, key) for p, r in RAFT_NAMES if re.match(p, key)), key)
        out[f"module.{name}"] = t
    out["module.cnet.conv1.weight"] = torch.randn(64, 3, 7, 7)   # RAFT-Stereo's context encoder: ignored
    out["module.fnet.conv1.weight"] = torch.randn(64, 3, 7, 7)
    return out


@pytest.fixture(scope="module")
def raft_import(tmp_path_factory: pytest.TempPathFactory) -> tuple[torch.nn.Module, Path]:
    """(original, its RAFT-Stereo-style checkpoint)."""
    original = raft_original()
    file = tmp_path_factory.mktemp("raft") / "raftstereo-ir.pth"
    torch.save({"model": raft_state_dict(original), "optimizer": {}, "steps": 100}, file)
    return original, file


def test_the_raft_stereo_style_checkpoint_predicts_as_the_original(
        env: SimpleNamespace, raft_import: tuple[torch.nn.Module, Path], export_once, tmp_path: Path) -> None:
    from litematch_sdk.backends.openvino_backend import OpenVinoBackend
    from litematch_sdk.backends.ort_backend import OrtBackend

    original, file = raft_import
    import_weights(file, name="raft-ir", variant="ir", map_ref=RAFT_MAP, config=RAFT_ARCH)
    model, info = load_model("raft-ir")
    assert model.ir.gate is None and not model.ir.uses_base_mask
    want = predict(original)
    assert np.abs(want - predict(raft_original())).max() == 0                     # the original is reproducible
    assert np.abs(predict(model) - want).max() < 1e-4
    assert np.abs(predict(model) - predict(build_model("ir", config=model.cfg).eval())).max() > 0.1  # the head acts
    graph = export_once(model, tmp_path / "raft.onnx", dynamic=False, height=SIZE[0], width=SIZE[1], verify=False,
                        weights_sha256=info.sha256).path           # the parity check is below
    left, right = (t.numpy() for t in pair())
    for backend in (OrtBackend(graph, threads=1), OpenVinoBackend(graph, precision="f32", threads=1, cache_dir=None)):
        assert np.abs(backend.run(left, right)[0] - want).max() < 1e-4, type(backend).__name__
    prov = find_entry("raft-ir")["provenance"]
    assert prov["imported"]["sha256"] == sha256_file(file) and prov["imported"]["layout"] == "model"
    assert prov["imported"]["map_sha256"] == sha256_file(RAFT_MAP) and prov["imported"]["ignored"] == 2


def test_the_map_is_needed_and_scales_carry_a_convention(env: SimpleNamespace,
                                                         raft_import: tuple[torch.nn.Module, Path]) -> None:
    """Without the sign flips the import loads but predicts otherwise; our default motion input, disparity /
    bins, is the raw input with its readers' weights scaled by the bins, which a map says with two scale ops."""
    original, file = raft_import
    raw = yaml.safe_load(RAFT_MAP.read_text())
    unsigned = {**raw, "transforms": [raw["transforms"][0], {**raw["transforms"][-1],
                                                             "ops": raw["transforms"][-1]["ops"][:1]}]}
    (env.tmp / "unsigned.yaml").write_text(yaml.safe_dump(unsigned))
    wrong = convert(file, "ir", env.tmp / "unsigned.yaml", RAFT_ARCH).model
    assert np.abs(predict(wrong) - predict(original)).max() > 0.1
    bins = original.cfg.disp_bins                      # 16: TINY's 64 px
    scaled = {**raw, "config": {**raw["config"], "ir_motion_input": "normalized"},
              "transforms": raw["transforms"] + [
                  {"tensor": r"ir\.motion\.disp1\.weight", "ops": [{"op": "scale", "factor": bins}]},
                  {"tensor": r"ir\.gru4\.conv[zrq]\.weight",
                   "ops": [{"op": "scale", "factor": bins, "dim": 1, "index": 254}]}]}
    (env.tmp / "scaled.yaml").write_text(yaml.safe_dump(scaled))
    model = convert(file, "ir", env.tmp / "scaled.yaml", RAFT_ARCH).model
    assert model.ir.motion_div == bins
    assert np.abs(predict(model) - predict(original)).max() < 1e-4


# --------------------------------------------------------------------------- compose

def test_compose_takes_stage1_from_one_and_the_rest_from_the_ir_checkpoint(env: SimpleNamespace) -> None:
    from litematch_sdk.data.provenance import record
    from litematch_sdk.weights import save_checkpoint

    def history(steps: int, out: str) -> dict:
        return {"provenance": {"data": "synthetic", "steps": steps, "hardware": "cpu", "command": f"train {out}"}}

    s1, ir = tiny_model("base", seed=1), tiny_model("ir", seed=2)
    s1_file = save_checkpoint(env.tmp / "s1.pt", s1, meta=history(300, "runs/s1"), half=False)
    ir_file = save_checkpoint(env.tmp / "ir.pt", ir, meta=history(200, "runs/ir"), half=False)
    out = env.tmp / "ir_init.pt"
    result = run("compose", "--stage1", str(s1_file), "--ir", str(ir_file), "--out", str(out))
    assert result.exit_code == 0, result.output
    model, _ = load_model(out)
    s1_state, ir_state = s1.state_dict(), ir.state_dict()
    for key, value in model.state_dict().items():
        source = s1_state if key.split(".")[0] in ("e1", "e2", "fusions", "cost_refine") else ir_state
        assert torch.equal(value, source[key].half().float()), key
    assert any(not torch.equal(s1_state[k], ir_state[k]) for k in s1_state if k.startswith("e1."))
    assert run("add", str(out), "--name", "init", "--variant", "ir").exit_code == 0
    prov = find_entry("init")["provenance"]
    assert prov["command"] == f"litematch weights compose --stage1 {s1_file} --ir {ir_file} --out {out}"
    parents = prov["composed"]
    assert (parents["stage1"]["command"], parents["stage1"]["steps"], parents["stage1"]["sha256"]) == (
        "train runs/s1", 300, sha256_file(s1_file))
    assert (parents["stage2"]["command"], parents["stage2"]["steps"]) == ("train runs/ir", 200)
    row = next(line for line in run("list").output.splitlines() if line.startswith("init "))
    assert "2 runs, 500 steps, composed" in row
    trained = record({"data": "synthetic"}, 7, "cpu", {"provenance": prov})      # `train --init ir_init.pt`
    assert trained["init"]["composed"]["stage1"]["steps"] == 300
