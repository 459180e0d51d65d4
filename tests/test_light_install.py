"""The light install: the core dependencies leave torch out, and a manifest entry's exported graph
runs, is verified and is listed without torch, onnx or onnxscript (subprocesses in which they are
unimportable). The session's tiny checkpoint is registered in a tmp manifest and its graph exported
by `add_graph` through the session's `export_once` (the same export as `tiny_graph`'s, run once per
session); everything else reuses it.
"""
from __future__ import annotations

import inspect
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import onnx
import pytest
from click.testing import CliRunner

from litematch_sdk import StereoMatcher
from litematch_sdk.backends.registry import auto_backend
from litematch_sdk.cli import main
from litematch_sdk.core.onnx_meta import read_metadata
from litematch_sdk.exporting.export import FP16_MEAN_ABS_TOL, FP32_MAX_ABS_TOL
from litematch_sdk.io import load_image
from litematch_sdk.weights import (
    ChecksumError,
    WeightsError,
    add_entry,
    add_graph,
    entry_errors,
    find_entry,
    load_model,
    sha256_file,
)

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "examples" / "data"
SAMPLE = (str(DATA / "left.png"), str(DATA / "right.png"))
EXPORT_SIZE = (64, 128)
#: Prepended to every light subprocess: the torch extra is absent.
NO_TORCH = "import sys\nfor _m in ('torch', 'onnx', 'onnxscript'):\n    sys.modules[_m] = None\n"

@pytest.fixture(scope="module")
def release(tmp_path_factory: pytest.TempPathFactory, tiny_ckpt: Path, export_once) -> SimpleNamespace:
    """A manifest with the tiny checkpoint 'tiny' (alias 'tinybase') and its graph, and 'plain' without one.

    'tiny' is the session's `tiny_ckpt`, and add_graph's export goes through `export_once`: the same
    checkpoint exported with the same arguments as `tiny_graph`, so its dynamo export runs once per session."""
    root = tmp_path_factory.mktemp("release")
    ns = SimpleNamespace(manifest=root / "manifest", home=root / "home", root=root)
    (ns.manifest / "files").mkdir(parents=True)
    with pytest.MonkeyPatch.context() as mp:
        _point_at(mp, ns)
        mp.setattr("litematch_sdk.exporting.export.export_onnx", export_once)
        ns.ckpt = Path(shutil.copyfile(tiny_ckpt, ns.manifest / "files" / "tiny.pt"))
        ns.model = load_model(ns.ckpt)[0]
        add_entry(ns.ckpt, name="tiny", variant="base", aliases=("tinybase",), manifest_dir=ns.manifest)
        shutil.copyfile(ns.ckpt, ns.manifest / "files" / "plain.pt")
        add_entry(ns.manifest / "files" / "plain.pt", name="plain", variant="base", manifest_dir=ns.manifest)
        ns.graph = add_graph("tiny", manifest_dir=ns.manifest, size=EXPORT_SIZE)
        ns.entry = find_entry("tiny")
    return ns


def _point_at(mp: pytest.MonkeyPatch, ns: SimpleNamespace) -> None:
    mp.setenv("LITEMATCH_MANIFEST_DIR", str(ns.manifest))
    mp.setenv("LITEMATCH_HOME", str(ns.home))
    mp.delenv("LITEMATCH_OFFLINE", raising=False)


@pytest.fixture
def copy(release: SimpleNamespace, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> SimpleNamespace:
    """A private copy of the release, pointed at, for tests that damage it."""
    ns = SimpleNamespace(manifest=tmp_path / "manifest", home=tmp_path / "home")
    shutil.copytree(release.manifest, ns.manifest)
    ns.graph = ns.manifest / "files" / "tiny.onnx"
    _point_at(monkeypatch, ns)
    return ns


def light(code: str, ns: SimpleNamespace, cwd: Path) -> subprocess.CompletedProcess[str]:
    """Run `code` in a fresh interpreter where torch, onnx and onnxscript cannot be imported."""
    env = {**os.environ, "LITEMATCH_MANIFEST_DIR": str(ns.manifest), "LITEMATCH_HOME": str(ns.home),
           "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", NO_TORCH + code], env=env, cwd=cwd, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return out


# --------------------------------------------------------------------------- packaging

def _name(requirement: str) -> str:
    return re.match(r"[A-Za-z0-9._-]+", requirement)[0].lower()


def test_core_dependencies_leave_torch_out() -> None:
    tomllib = pytest.importorskip("tomllib")
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    core = {_name(r) for r in project["dependencies"]}
    assert not core & {"torch", "onnx", "onnxscript"}, "torch and its exporters belong in the [torch] extra"
    assert {"numpy", "opencv-python-headless", "pillow", "click", "onnxruntime"} <= core
    extras = project["optional-dependencies"]
    torch_req = next(r for r in extras["torch"] if _name(r) == "torch")
    assert ">=" in torch_req and "==" not in torch_req, "the [torch] extra takes a version range, not a pin"
    assert {"onnx", "onnxscript"} <= {_name(r) for r in extras["torch"]}
    assert "litematch-sdk[torch]" in extras["test"] and "torch==2.13.0" in extras["test"]
    package_data = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert "files/*.onnx" in package_data["litematch_sdk.weights_manifest"], "shipped graphs must be in the wheel"


# --------------------------------------------------------------------------- registration

def test_add_graph_records_the_graph_of_the_checkpoint(release: SimpleNamespace) -> None:
    graph = release.entry["graph"]
    assert release.graph == release.manifest / "files" / "tiny.onnx"
    assert graph == {"file": "tiny.onnx", "size_bytes": release.graph.stat().st_size,
                     "sha256": sha256_file(release.graph), "checkpoint_sha256": sha256_file(release.ckpt),
                     "precision": "fp32", "iters": None,
                     "command": "litematch export --weights tiny -o tiny.onnx --height 64 --width 128", "urls": []}
    meta = read_metadata(release.graph)
    assert (meta["weights_sha256"], meta["random_init"], meta["dynamic"]) == (graph["checkpoint_sha256"], False, True)
    assert entry_errors(json.loads((release.manifest / "tiny.json").read_text()), "tiny") == []


def test_entry_refuses_a_graph_of_other_weights(release: SimpleNamespace) -> None:
    entry = release.entry
    other = {**entry, "graph": {**entry["graph"], "checkpoint_sha256": "0" * 64, "iters": 4}}
    errors = entry_errors(other, "tiny")
    assert any("$.graph.checkpoint_sha256 differs from $.sha256" in e and "add-graph tiny --force" in e
               for e in errors)
    assert "$.graph.iters 4 must equal $.default_iters None" in errors
    assert entry_errors({**entry, "graph": {**entry["graph"], "file": "tiny.pt"}}, "tiny")   # schema: .onnx only


def test_add_graph_refuses_to_clobber(copy: SimpleNamespace) -> None:
    before = copy.graph.read_bytes()
    with pytest.raises(WeightsError, match=r"'tiny' already lists the graph tiny.onnx; pass replace=True"):
        add_graph("tinybase", manifest_dir=copy.manifest)
    with pytest.raises(WeightsError, match=r"plain.onnx already exists; pass replace=True"):
        shutil.copyfile(copy.graph, copy.manifest / "files" / "plain.onnx")
        add_graph("plain", manifest_dir=copy.manifest)
    with pytest.raises(WeightsError, match=r"no entry named 'nope' in"):
        add_graph("nope", manifest_dir=copy.manifest)
    assert copy.graph.read_bytes() == before


def test_the_recorded_command_repeats_the_export_of_add_graph(copy: SimpleNamespace, tmp_path: Path,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    """`litematch export` with the recorded command calls the exporter exactly as add_graph did (the
    dynamo export is deterministic, so the graph is the same up to its export date)."""
    import litematch_sdk.exporting.export as export

    defaults = {k: p.default for k, p in inspect.signature(export.export_onnx).parameters.items()}
    calls = []

    def fake_export(model, path, **kw):
        calls.append((model.cfg, kw))
        raise export.ExportError("stop here")

    monkeypatch.setattr(export, "export_onnx", fake_export)
    with pytest.raises(WeightsError, match="stop here"):
        add_graph("tiny", manifest_dir=copy.manifest, size=EXPORT_SIZE, replace=True)
    monkeypatch.chdir(tmp_path)
    args = shlex.split(find_entry("tiny")["graph"]["command"])
    assert args[:2] == ["litematch", "export"]
    result = CliRunner().invoke(main, args[1:])
    assert result.exit_code == 1 and "stop here" in result.output
    (cfg_a, kw_a), (cfg_b, kw_b) = calls
    kw_a.pop("log")
    assert cfg_a == cfg_b and kw_a == {k: v for k, v in kw_b.items() if k in kw_a}
    rest = {k: v for k, v in kw_b.items() if k not in kw_a}               # what add_graph leaves at the defaults
    assert rest and rest == {k: defaults[k] for k in rest}
    assert kw_a["weights_sha256"] == find_entry("tiny")["sha256"] and kw_a["random_init"] is False


# --------------------------------------------------------------------------- serving, verified

def test_matcher_runs_the_listed_graph_verified(copy: SimpleNamespace) -> None:
    result = StereoMatcher("tinybase", backend="onnxruntime").predict(*SAMPLE)
    meta = result.metadata
    assert (meta["backend"], meta["model"], meta["graph"]) == ("onnxruntime", "tiny", str(copy.graph))
    assert meta["weights_sha256"] == find_entry("tiny")["sha256"] and meta["random_init"] is False
    assert StereoMatcher("tinybase", backend="torch").info["backend"] == "torch"       # torch asked: the checkpoint
    assert StereoMatcher("plain", backend="torch").info["model"] == "plain"

    data = bytearray(copy.graph.read_bytes())
    data[len(data) // 2] ^= 0xFF
    copy.graph.write_bytes(bytes(data))
    with pytest.raises(ChecksumError, match=r"checksum mismatch for .*tiny.onnx.* reinstall litematch-sdk"):
        StereoMatcher("tinybase")
    result = CliRunner().invoke(main, ["weights", "verify"])
    assert result.exit_code == 1 and "tiny: ok" in result.output
    assert "tiny graph: FAILED: checksum mismatch" in result.output
    assert "1 of 3 file(s) failed verification" in result.output
    copy.graph.unlink()
    with pytest.raises(WeightsError, match=r"the exported graph of 'tiny' is not on this machine"):
        StereoMatcher("tinybase")


def test_a_listed_graph_of_other_weights_is_refused(copy: SimpleNamespace) -> None:
    """A graph whose bytes match the manifest but whose metadata names other weights is not run."""
    proto = onnx.load(str(copy.graph))
    props = {p.key: p.value for p in proto.metadata_props}
    onnx.helper.set_model_props(proto, {**props, "weights_sha256": json.dumps("1" * 64)})
    onnx.save(proto, str(copy.graph))
    path = copy.manifest / "tiny.json"
    entry = json.loads(path.read_text())
    entry["graph"].update(sha256=sha256_file(copy.graph), size_bytes=copy.graph.stat().st_size)
    path.write_text(json.dumps(entry))
    with pytest.raises(WeightsError, match=r"listed as the exported graph of 'tiny', but its metadata says "
                                           r"weights_sha256='1111"):
        StereoMatcher("tiny", backend="onnxruntime")


# --------------------------------------------------------------------------- without torch

LIGHT_PREDICT = """
import json
from litematch_sdk import StereoMatcher
from litematch_sdk.core.extras import MissingExtraError
import numpy as np
auto = StereoMatcher("tinybase")
ort = StereoMatcher("tinybase", backend="onnxruntime")
np.save("ort.npy", ort.predict("{left}", "{right}").disparity)
print(json.dumps({{"auto": auto.predict("{left}", "{right}").metadata["backend"], "ort": ort.info["graph"]}}))
errors = []
for kwargs in ({{"model": "tiny", "backend": "torch"}}, {{"model": "tiny", "random_init": True}},
               {{"model": "plain"}}):
    try:
        StereoMatcher(**kwargs)
    except MissingExtraError as e:
        errors.append(str(e))
for module in ("litematch_sdk.exporting.export", "litematch_sdk.weights.checkpoint",
               "litematch_sdk.backends.torch_backend"):
    try:
        __import__(module)
    except MissingExtraError as e:
        errors.append(str(e))
print(json.dumps(errors))
print(json.dumps(sorted(m for m, v in sys.modules.items() if v is not None and m.split(".")[0] in ("torch", "onnx"))))
"""


def test_predict_without_torch_runs_the_graph_and_matches_torch(release: SimpleNamespace, tmp_path: Path) -> None:
    out = light(LIGHT_PREDICT.format(left=SAMPLE[0], right=SAMPLE[1]), release, tmp_path)
    ran, errors, imported = (json.loads(line) for line in out.stdout.splitlines()[-3:])
    assert ran == {"auto": auto_backend("cpu", graph=True, random_init=False), "ort": str(release.graph)}
    assert imported == []
    assert len(errors) == 6 and all('pip install "litematch-sdk[torch]"' in e for e in errors)
    assert errors[0].startswith("backend='torch' needs torch") and errors[1].startswith("random_init=True")
    assert errors[2].startswith("running the checkpoint 'plain' (its manifest entry lists no exported graph")
    assert errors[3].startswith("ONNX export needs torch")
    expected = StereoMatcher(str(release.ckpt), backend="torch").predict(*SAMPLE).disparity
    assert np.abs(np.load(tmp_path / "ort.npy") - expected).max() <= FP32_MAX_ABS_TOL


LIGHT_CLI = """
import json
from click.testing import CliRunner
from litematch_sdk.cli import main
for args in {commands!r}:
    r = CliRunner().invoke(main, args)
    print(json.dumps({{"code": r.exit_code, "out": r.output}}))
"""


def test_cli_without_torch(release: SimpleNamespace, tmp_path: Path) -> None:
    commands = [["infer", *SAMPLE, "-o", "d.png", "--raw", "d.npy", "--model", "tiny"],
                ["weights", "list"], ["weights", "list", "--json"], ["weights", "verify", "tiny"],
                ["weights", "fetch", "tinybase"],
                ["info", str(release.graph)], ["info", str(release.graph), "--json"],
                ["export", "--weights", "tiny"], ["weights", "add-graph", "plain"], ["train", "--stage", "1"]]
    out = light(LIGHT_CLI.format(commands=commands), release, tmp_path)
    infer, table, rows, verify, fetch, info, info_json, export, add_graph_, train = \
        (json.loads(line) for line in out.stdout.splitlines())
    assert infer["code"] == 0, infer["out"]
    assert load_image(tmp_path / "d.png").shape == (320, 640, 3) and np.load(tmp_path / "d.npy").shape == (320, 640)

    assert table["code"] == 0
    lines = table["out"].splitlines()
    assert lines[0].split() == ["NAME", "ALIASES", "VARIANT", "PARAMS", "SIZE", "SHA256", "PRESENT", "GRAPH", "HISTORY",
                                "CARD", "METRICS"]
    params = sum(p.numel() for p in release.model.parameters())          # from the manifest: no torch to count them
    assert lines[2].split()[:4] == ["tiny", "tinybase", "base", f"{params / 1e6:.2f}M"]
    assert lines[2].split()[7:] == ["yes", "fp32", "-", "-", "-"]       # no HISTORY recorded, no card, no metrics
    assert lines[1].split()[7:] == ["yes", "-", "-", "-", "-"]          # plain: no graph
    tiny = next(r for r in json.loads(rows["out"]) if r["name"] == "tiny")
    assert (tiny["params"], tiny["graph_present"], tiny["graph_local_path"]) == (params, True, str(release.graph))

    assert verify["code"] == 0
    assert verify["out"].splitlines() == [f"tiny: ok ({release.ckpt})", f"tiny graph: ok ({release.graph})"]
    assert fetch["code"] == 0 and fetch["out"].splitlines() == [str(release.ckpt), str(release.graph)]

    assert info["code"] == 0 and "nodes: not listed: install onnx" in info["out"]
    described = json.loads(info_json["out"])
    assert described["metadata"]["weights_sha256"] == release.entry["sha256"] and described["missing_metadata"] == []
    assert [(v["name"], v["dtype"]) for v in described["inputs"]] == [("left", "float32"), ("right", "float32")]
    assert described["op_histogram"] is None

    for result, what in ((export, "`litematch export` needs torch"), (add_graph_, "ONNX export needs torch"),
                         (train, "`litematch train` needs torch")):
        assert result["code"] == 1 and f'Error: {what}, which is not installed: pip install "litematch-sdk[torch]"' \
            in result["out"], result["out"]
        assert "Traceback" not in result["out"]


# --------------------------------------------------------------------------- the shipped graphs

def _shipped_graphs() -> list[str]:
    """Names of the package manifest's entries that list a graph (read raw: collected before any fixture)."""
    names = []
    for path in sorted((REPO / "weights_manifest").glob("*.json")):
        entry = json.loads(path.read_text())
        if path.name != "schema.json" and entry.get("graph"):
            names.append(entry["name"])
    return names


@pytest.mark.parametrize("name", _shipped_graphs())
def test_shipped_graph_matches_its_checkpoint_on_the_sample(name: str, isolated_home: Path,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("LITEMATCH_MANIFEST_DIR")                    # the package's own manifest
    graph = StereoMatcher(name, backend="onnxruntime")
    assert graph.info["graph"].endswith(find_entry(name)["graph"]["file"])
    got = graph.predict(*SAMPLE).disparity
    want = StereoMatcher(name, backend="torch").predict(*SAMPLE).disparity
    diff = np.abs(got - want)
    if find_entry(name)["graph"]["precision"] == "fp16":
        assert diff.mean() <= FP16_MEAN_ABS_TOL
    else:
        assert diff.max() <= FP32_MAX_ABS_TOL


def test_the_base_release_ships_its_graph(isolated_home, monkeypatch):
    # The light install's first command runs this graph: the base release must list it and ship it.
    from litematch_sdk.weights.manifest import find_entry, shipped_dir

    monkeypatch.delenv("LITEMATCH_MANIFEST_DIR")
    entry = find_entry("base")
    assert entry.get("graph") and (shipped_dir() / "files" / entry["graph"]["file"]).is_file()
    assert entry["graph"]["checkpoint_sha256"] == entry["sha256"]
