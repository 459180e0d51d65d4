"""Clear messages instead of tracebacks, found before the work is done."""
from __future__ import annotations

import os
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner, Result

from litematch_sdk import StereoMatcher
from litematch_sdk.cli import main
from litematch_sdk.weights import UnsafeCheckpointError, WeightsError, read_checkpoint

pytestmark = pytest.mark.filterwarnings("ignore:LiteMatch is running with UNTRAINED")


@pytest.fixture(autouse=True)
def home(isolated_home: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """`isolated_home` (empty manifest and cache, one torch thread), working in tmp_path."""
    monkeypatch.chdir(tmp_path)
    return tmp_path

class Payload:
    """Unpickling this would create a file: proof that code ran."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (os.system, (f"touch {self.marker}",))


def cli(*args: str) -> Result:
    return CliRunner().invoke(main, list(args))


def user_error(res: Result, message: str, code: int = 1) -> None:
    assert res.exit_code == code, res.output
    assert message in res.output and "Traceback" not in res.output


# --------------------------------------------------------------------------- pickles with code

@pytest.mark.parametrize("how", ["pickle", "torch.save"])
def test_a_pickle_with_code_is_named_as_such_and_never_runs(home: Path, how: str) -> None:
    marker = home / "code-ran"
    path = home / "evil.pt"
    if how == "pickle":                                   # protocol 4: the safe unpickler stops at FRAME
        path.write_bytes(pickle.dumps({"state_dict": Payload(marker)}))
    else:
        torch.save({"state_dict": Payload(marker)}, path)
    with pytest.raises(UnsafeCheckpointError,
                       match=r"contains pickled Python objects or code \(it imports "
                             r"(posix|os)\.system\).*It was not loaded and none of its code ran"):
        read_checkpoint(path)
    assert not marker.exists()


def test_a_damaged_file_is_still_called_damaged(home: Path) -> None:
    (home / "cut.pt").write_bytes(b"\x80\x04garbage")
    with pytest.raises(WeightsError, match="truncated or corrupt") as err:
        read_checkpoint(home / "cut.pt")
    assert not isinstance(err.value, UnsafeCheckpointError)


# --------------------------------------------------------------------------- train

def test_train_resume_of_an_unsafe_pickle_is_a_message(home: Path) -> None:
    marker = home / "code-ran"
    torch.save({"model": {}, "opt": Payload(marker), "step": 1}, home / "trainer_state.pt")
    res = cli("train", "--stage", "1", "--steps", "1", "--resume", "trainer_state.pt", "--out", "run")
    user_error(res, "refusing to load trainer_state.pt: it contains pickled Python objects or code")
    assert "a trainer state holds only tensors" in res.output and not marker.exists()
    user_error(cli("train", "--stage", "1", "--resume", "nope.pt"), "--resume nope.pt: file not found")
    torch.save({"weights": torch.zeros(2)}, home / "other.pt")
    user_error(cli("train", "--stage", "1", "--resume", "other.pt"), "is not a trainer state")


@pytest.mark.parametrize("crop", ["0x0", "-32x64", "16x32"])
def test_train_crop_below_the_minimum_is_a_usage_error(crop: str) -> None:
    user_error(cli("train", "--stage", "1", "--crop", crop), "of at least 32 px", code=2)


# --------------------------------------------------------------------------- eval / bench --json

def test_eval_json_target_is_checked_before_evaluating(home: Path) -> None:
    (home / "blocker").write_text("a file, not a folder")
    res = cli("eval", "--dataset", "synthetic", "--pairs", "1", "--size", "64x64", "--random-weights",
              "--backend", "torch", "--json", "blocker/eval.json")
    user_error(res, "cannot write --json blocker/eval.json: blocker is a file, not a folder")
    assert "EPE" not in res.output                         # nothing was evaluated


def test_bench_json_target_is_checked_before_measuring(home: Path) -> None:
    (home / "blocker").write_text("x")
    res = cli("bench", "--backend", "torch", "--size", "64x64", "--runs", "1", "--warmup", "0",
              "--json", "blocker/rows.json")
    user_error(res, "cannot write --json blocker/rows.json: blocker is a file")
    assert "measuring" not in res.output


# --------------------------------------------------------------------------- thread count

def test_a_matchers_thread_count_is_what_torch_runs_with() -> None:
    first = StereoMatcher("base", backend="torch", random_init=True, threads=2)
    assert first.info["threads"] == 2
    StereoMatcher("base", backend="torch", random_init=True, threads=1)       # process-wide in torch
    assert first.info["threads"] == torch.get_num_threads() == 1
    img = np.random.default_rng(0).integers(0, 255, (32, 64, 3), dtype=np.uint8)
    assert first.predict(img, img).metadata["threads"] == 1
