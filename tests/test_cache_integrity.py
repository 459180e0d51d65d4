"""Nothing cached is trusted without proof.

A graph in ``<home>/onnx`` is used only when its sha256 matches the record written at export
and both the record and the graph's metadata name the checkpoint (weights sha256, variant,
iters, SDK version, not random). Planted, stale and corrupt graphs are discarded with a
warning and exported again; the OpenVINO compiled-blob cache is checked the same way.
Exports are faked with the echo graph (real metadata) so each test takes milliseconds.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from helpers import echo_graph, rgb
from litematch_sdk import StereoMatcher, __version__
from litematch_sdk.backends import BackendError, GraphLoadError
from litematch_sdk.backends.openvino_backend import OpenVinoBackend
from litematch_sdk.core.onnx_meta import read_metadata
from litematch_sdk.exporting.cache import graph_identity, onnx_cache_dir, onnx_cache_key, record_path, write_record
from litematch_sdk.io.cache import (
    BLOB_RECORD,
    CacheWarning,
    sha256_of,
)
from litematch_sdk.weights import sha256_file

pytestmark = [pytest.mark.usefixtures("isolated_home")]
OTHER_SHA = "cd" * 32


@pytest.fixture
def exports(monkeypatch: pytest.MonkeyPatch) -> list[Path]:
    """export_onnx replaced by one writing the echo graph with the metadata a real export has."""
    calls: list[Path] = []

    def export(model: Any, path: Any, **kw: Any) -> None:
        calls.append(Path(path))
        echo_graph(Path(path), weights_sha256=kw["weights_sha256"], random_init=kw["random_init"],
                   variant=model.cfg.variant, iters=kw["iters"])

    monkeypatch.setattr("litematch_sdk.exporting.export.export_onnx", export)
    return calls


@pytest.fixture
def cached(tiny_ckpt: Path) -> tuple[Path, dict[str, Any]]:
    """Where the tiny checkpoint's graph is cached, and what it must say about itself."""
    sha = sha256_file(tiny_ckpt)
    path = onnx_cache_dir() / f"{onnx_cache_key(sha, 'base', None)}.onnx"
    path.parent.mkdir(parents=True, exist_ok=True)
    return path, graph_identity(sha, "base", None)


def assert_rebuilt(path: Path, identity: dict[str, Any]) -> None:
    meta = read_metadata(path)
    assert {k: meta[k] for k in identity} == identity
    record = json.loads(record_path(path).read_text())
    assert isinstance(record.pop("parity"), list)            # the export's parity, shown by a later `export`
    assert record == {"sha256": sha256_of(path), **identity}


def test_first_export_writes_the_record_and_the_second_run_trusts_it(tiny_ckpt: Path, cached, exports) -> None:
    path, identity = cached
    m = StereoMatcher(tiny_ckpt, backend="onnxruntime")
    assert exports == [path] and m.info["graph"] == str(path)
    assert_rebuilt(path, identity)
    StereoMatcher(tiny_ckpt, backend="onnxruntime")
    assert len(exports) == 1


@pytest.mark.parametrize("planted", [
    {"random_init": True, "weights_sha256": OTHER_SHA},       # hostile: a planted graph claiming random weights
    {"weights_sha256": OTHER_SHA},
    {"variant": "ir", "iters": 4},
    {"sdk_version": "0.0.0-old"},
])
def test_a_planted_graph_with_a_forged_record_is_replaced(tiny_ckpt: Path, cached, exports, planted: dict) -> None:
    path, identity = cached
    echo_graph(path, **{"weights_sha256": identity["weights_sha256"], **planted})
    write_record(path, identity)                 # even a record that matches the file and names the checkpoint
    with pytest.warns(CacheWarning, match=r"discarding the cached ONNX graph .*its metadata names other weights"):
        m = StereoMatcher(tiny_ckpt)
    assert exports == [path] and m.info["backend"] == "openvino"
    assert_rebuilt(path, identity)
    assert m.info["weights_sha256"] == read_metadata(path)["weights_sha256"] == identity["weights_sha256"]


def test_a_planted_graph_without_a_record_is_replaced(tiny_ckpt: Path, cached, exports) -> None:
    path, identity = cached
    echo_graph(path, weights_sha256=identity["weights_sha256"], random_init=True)
    with pytest.warns(CacheWarning, match=r"integrity record .*\.json is missing or unreadable"):
        StereoMatcher(tiny_ckpt, backend="onnxruntime")
    assert exports == [path]
    assert_rebuilt(path, identity)


def test_a_record_naming_other_weights_is_refused(tiny_ckpt: Path, cached, exports) -> None:
    path, identity = cached
    echo_graph(path, weights_sha256=identity["weights_sha256"])
    write_record(path, {**identity, "weights_sha256": OTHER_SHA})
    with pytest.warns(CacheWarning, match=r"its record names other weights: weights_sha256='cdcd"):
        StereoMatcher(tiny_ckpt, backend="onnxruntime")
    assert_rebuilt(path, identity)


@pytest.mark.parametrize("damage", ["truncate", "flip", "replace"])
def test_a_corrupt_graph_is_detected_discarded_and_rebuilt(tiny_ckpt: Path, cached, exports, damage: str) -> None:
    """Before, a damaged cache broke every auto run until deleted by hand."""
    path, identity = cached
    StereoMatcher(tiny_ckpt, backend="onnxruntime")
    data = path.read_bytes()
    path.write_bytes({"truncate": data[: len(data) // 2], "flip": data[:-8] + bytes(8), "replace": b"junk"}[damage])
    with pytest.warns(CacheWarning, match="sha256 differs from the one recorded at export: the file is corrupt"):
        m = StereoMatcher(tiny_ckpt)
    assert len(exports) == 2 and m.predict(rgb(64, 96), rgb(64, 96)).disparity.shape == (64, 96)
    assert_rebuilt(path, identity)


def test_a_verified_graph_the_runtime_cannot_load_is_rebuilt_once(tiny_ckpt: Path, cached, exports,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    from litematch_sdk.backends import ort_backend

    StereoMatcher(tiny_ckpt, backend="onnxruntime")
    real, failures = ort_backend.OrtBackend, []

    def flaky(*args: Any, **kw: Any) -> Any:
        if not failures:
            failures.append(1)
            raise GraphLoadError("onnxruntime cannot load it")
        return real(*args, **kw)

    monkeypatch.setattr(ort_backend, "OrtBackend", flaky)
    with pytest.warns(CacheWarning, match="onnxruntime cannot load it; exporting the checkpoint again"):
        m = StereoMatcher(tiny_ckpt, backend="onnxruntime")
    assert len(exports) == 2 and m.info["backend"] == "onnxruntime"


def test_when_the_re_export_fails_auto_falls_back_to_torch(tiny_ckpt: Path, cached,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    path, identity = cached
    echo_graph(path, weights_sha256=OTHER_SHA, random_init=True)
    write_record(path, identity)

    def broken(*_: Any, **__: Any) -> None:
        raise RuntimeError("exporter exploded")

    monkeypatch.setattr("litematch_sdk.exporting.export.export_onnx", broken)
    with pytest.warns(UserWarning) as caught:
        m = StereoMatcher(tiny_ckpt)
    assert m.info["backend"] == "torch" and not path.exists() and not record_path(path).exists()
    assert any(isinstance(w.message, CacheWarning) for w in caught)
    with pytest.raises(BackendError, match="exporting .* to ONNX failed"):
        StereoMatcher(tiny_ckpt, backend="openvino")


# --------------------------------------------------------------------------- OpenVINO compiled blobs

def blobs(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.name != BLOB_RECORD)


def test_compiled_blobs_are_recorded_and_reused(tmp_path: Path) -> None:
    graph = echo_graph(tmp_path / "echo.onnx")
    first = OpenVinoBackend(graph, "f32")
    folder = first.cache_dir
    assert folder is not None and folder.parent.name == "openvino" and graph.name not in str(folder)
    record = json.loads((folder / BLOB_RECORD).read_text())
    assert record and record == {p.name: sha256_of(p) for p in blobs(folder)}
    OpenVinoBackend(graph, "f32")
    assert json.loads((folder / BLOB_RECORD).read_text()) == record


@pytest.mark.parametrize("damage", ["blob", "extra", "record"])
def test_a_tampered_compiled_cache_is_discarded_and_recompiled(tmp_path: Path, damage: str) -> None:
    graph = echo_graph(tmp_path / "echo.onnx")
    folder = OpenVinoBackend(graph, "f32").cache_dir
    blob = blobs(folder)[0]
    if damage == "blob":
        blob.write_bytes(blob.read_bytes()[:-16] + bytes(16))
    elif damage == "extra":
        (folder / "planted.blob").write_bytes(b"x" * 64)
    else:
        (folder / BLOB_RECORD).write_text("{not json")
    with pytest.warns(CacheWarning, match="discarding the cached OpenVINO compiled model"):
        backend = OpenVinoBackend(graph, "f32")
    left = np.ascontiguousarray(rgb(64, 96).transpose(2, 0, 1)[None], dtype=np.float32)
    np.testing.assert_array_equal(backend.run(left, left)[0], left[:, :1])
    assert not (folder / "planted.blob").exists()
    assert json.loads((folder / BLOB_RECORD).read_text()) == {p.name: sha256_of(p) for p in blobs(folder)}


def test_identity_names_this_sdk_version() -> None:
    assert graph_identity("ab" * 32, "ir", 4) == {"weights_sha256": "ab" * 32, "variant": "ir", "iters": 4,
                                                  "sdk_version": __version__, "random_init": False}


SPECIAL_FILES = r"""
import os, sys
from pathlib import Path
from litematch_sdk.exporting.cache import graph_identity, graph_problem, record_path
from litematch_sdk.io.cache import BLOB_RECORD, blobs_problem, sha256_of

root = Path(sys.argv[1])
identity = graph_identity("ab" * 32, "base", None)
for case in ("graph-fifo", "graph-zero", "record-fifo", "record-zero", "blob-record-fifo", "blob-zero"):
    d = root / case
    d.mkdir()
    graph = d / "g.onnx"
    if case.startswith("graph"):
        record_path(graph).write_text('{"sha256": "00"}')
        os.mkfifo(graph) if case.endswith("fifo") else graph.symlink_to("/dev/zero")
        print(case, "->", graph_problem(graph, identity), flush=True)
    elif case.startswith("record"):
        graph.write_bytes(b"not a graph")
        os.mkfifo(record_path(graph)) if case.endswith("fifo") else record_path(graph).symlink_to("/dev/zero")
        print(case, "->", graph_problem(graph, identity), flush=True)
    else:
        (d / "blob").write_bytes(b"blob")
        os.mkfifo(d / BLOB_RECORD) if case.endswith("fifo") else (d / "zero").symlink_to("/dev/zero")
        print(case, "->", blobs_problem(d), flush=True)
try:
    sha256_of(root / "graph-fifo" / "g.onnx")
except OSError as e:
    print("sha256_of ->", e)
"""


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
def test_fifos_and_devices_in_the_cache_are_refused_not_read(tmp_path: Path) -> None:
    """A FIFO or a /dev/zero link at a cache path hung the matcher (or read zeros forever): only
    regular files are opened, so each is a problem to discard. A child process under a timeout
    and a memory cap, so a regression cannot hang or exhaust the machine."""
    import resource
    import subprocess
    import sys

    def cap() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))

    out = subprocess.run([sys.executable, "-c", SPECIAL_FILES, str(tmp_path)], capture_output=True, text=True,
                         timeout=60, preexec_fn=cap)
    assert out.returncode == 0, out.stdout + out.stderr[-2000:]
    lines = dict(line.split(" -> ", 1) for line in out.stdout.splitlines())
    assert set(lines) == {"graph-fifo", "graph-zero", "record-fifo", "record-zero", "blob-record-fifo", "blob-zero",
                          "sha256_of"}, out.stdout
    assert all(v != "None" for v in lines.values()), out.stdout
    assert "not a regular file" in lines["sha256_of"]
