"""The wheel a user builds from the clone installs and runs: ``pip wheel --no-deps .`` of a copy of the
tracked files, installed with ``--no-deps`` into a fresh venv whose dependencies come from this
environment (a .pth file: nothing is downloaded).

What it proves: the wheel holds every subpackage, the data files (the serve page, the weights
manifest and its shipped graph, py.typed) and the ``litematch`` entry point, and a prediction with
the shipped model runs from the installed copy, not from the source tree. What it does not:
that the dependency pins resolve on a fresh machine (``--no-deps``), nor any extra.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def run(*cmd: str | Path, cwd: Path) -> str:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}      # nothing but the venv's own paths
    done = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, f"{cmd}: {done.stdout[-2000:]}\n{done.stderr[-3000:]}"
    return done.stdout


def test_the_wheel_installs_into_a_fresh_venv_and_predicts(tmp_path: Path) -> None:
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("needs the git clone (the wheel is built from its tracked files)")
    src = tmp_path / "src"
    for rel in run("git", "ls-files", "-z", cwd=REPO).split("\0"):
        if rel and (REPO / rel).is_file():
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / rel, src / rel)
    run(sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", tmp_path / "dist", ".",
        cwd=src)
    wheel, = (tmp_path / "dist").glob("litematch_sdk-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for want in ("litematch_sdk/py.typed", "litematch_sdk/serve/static/index.html",
                 "litematch_sdk/weights_manifest/litematch-base-synth-v5.json",
                 "litematch_sdk/weights_manifest/files/litematch-base-synth-v5.onnx"):
        assert want in names, want
    sources = {p.relative_to(REPO).as_posix() for p in (REPO / "litematch_sdk").rglob("*.py")}
    assert sources <= names, f"modules missing from the wheel: {sorted(sources - names)[:5]}"

    venv = tmp_path / "venv"
    run(sys.executable, "-m", "venv", "--without-pip", venv, cwd=tmp_path)
    py = venv / "bin" / "python"
    site = Path(run(py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])", cwd=tmp_path).strip())
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")       # numpy, cv2, onnxruntime, ...
    run(sys.executable, "-m", "pip", "--python", py, "install", "--no-deps", "-q", wheel, cwd=tmp_path)
    where = run(py, "-c", "import litematch_sdk; print(litematch_sdk.__file__)", cwd=tmp_path).strip()
    assert Path(where).is_relative_to(site), where                                  # the wheel's copy, not the clone

    work = tmp_path / "work"
    work.mkdir()
    img = np.random.default_rng(0).integers(0, 255, (64, 96, 3), np.uint8)
    cv2.imwrite(str(work / "l.png"), img)
    cv2.imwrite(str(work / "r.png"), np.roll(img, -3, axis=1))
    out = run(venv / "bin" / "litematch", "infer", "l.png", "r.png", "-o", "d.png", "--raw", "d.npy",
              "--backend", "onnxruntime", cwd=work)
    assert "wrote d.npy" in out and np.load(work / "d.npy").shape == (64, 96)
    assert "litematch_sdk.weights_manifest" in run(py, "-c", "import litematch_sdk.weights_manifest as m; "
                                                   "print(m.__name__)", cwd=work)
