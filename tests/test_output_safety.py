"""Outputs never clobber inputs or each other,
are checked before the model runs, are written all together, and batch pairs match by stem."""
from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner, Result

from helpers import write_pair
from litematch_sdk.cli import main
from litematch_sdk.io.stems import LEFT_MARKERS, RIGHT_MARKERS, glob_root, match_stems, stem_key
from litematch_sdk.io.targets import OutputError, check_targets, check_writable, write_together

ROOT = os.geteuid() == 0 if hasattr(os, "geteuid") else False


@pytest.fixture(autouse=True)
def home(isolated_home: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """`isolated_home` (empty manifest and cache, one torch thread), working in tmp_path."""
    monkeypatch.chdir(tmp_path)
    return tmp_path

def infer(*args: str) -> Result:
    return CliRunner().invoke(main, ["infer", *args, "--random-weights", "--backend", "torch"])


def refused_before_running(res: Result, message: str) -> None:
    """Exit 1 with `message`, no traceback, and the model never ran (no untrained-weights warning)."""
    assert res.exit_code == 1 and isinstance(res.exception, SystemExit), res.output
    assert message in res.stderr, res.stderr
    assert "Traceback" not in res.output and "UNTRAINED" not in res.stderr


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# --------------------------------------------------------------------------- item 6: outputs onto inputs

def test_output_equal_to_an_input_is_refused(home: Path) -> None:
    write_pair(home / "l.png", home / "r.png")
    before = snapshot(home)
    refused_before_running(infer("l.png", "r.png", "-o", "l.png"), "-o l.png is an input image")
    refused_before_running(infer("l.png", "r.png", "-o", "o.png", "--raw", "./r.png"), "--raw r.png is an input")
    (home / "link.png").symlink_to(home / "l.png")
    refused_before_running(infer("l.png", "r.png", "-o", "link.png"), "is an input image")
    assert snapshot(home) == {**before, "link.png": before["l.png"]}


def test_batch_output_into_the_left_folder_is_refused(home: Path) -> None:
    for name in ("a", "b"):
        write_pair(home / "L" / f"{name}.png", home / "R" / f"{name}.png", seed=ord(name))
    before = snapshot(home)
    res = infer("--left-dir", "L", "--right-dir", "R", "-o", "L")
    refused_before_running(res, "is an input image")
    assert snapshot(home) == before


def test_batch_outputs_must_not_replace_other_images_of_an_input_folder(home: Path) -> None:
    write_pair(home / "L" / "a.jpg", home / "R" / "a.jpg")
    cv2.imwrite(str(home / "L" / "a_conf.png"), np.zeros((8, 8), np.uint8))    # a photo of no pair
    before = snapshot(home)
    res = infer("--left-glob", "L/*.jpg", "--right-glob", "R/*.jpg", "-o", "L/../L", "--confidence", ".png")
    refused_before_running(res, "would overwrite the image")
    assert "a_conf.png in an input folder" in res.stderr
    assert snapshot(home) == before


# --------------------------------------------------------------------------- item 13: collisions

def test_two_outputs_of_one_pair_with_one_name_are_refused(home: Path) -> None:
    write_pair(home / "l.png", home / "r.png")
    refused_before_running(infer("l.png", "r.png", "-o", "X.png", "--raw", "X.png"),
                           "outputs collide: -o and --raw are all")
    refused_before_running(infer("l.png", "r.png", "-o", "out/X.png", "--confidence", "out/../out/X.png"),
                           "outputs collide")
    assert not (home / "X.png").exists() and not (home / "out").exists()


def test_a_pairs_raw_output_and_another_pairs_colour_map_collide(home: Path) -> None:
    for name in ("a", "a_disp"):
        write_pair(home / "L" / f"{name}.png", home / "R" / f"{name}.png", seed=len(name))
    res = infer("--left-dir", "L", "--right-dir", "R", "-o", "OUT", "--raw", ".png")
    refused_before_running(res, "outputs collide: the output of L/a.png and the output of L/a_disp.png")
    assert not (home / "OUT").exists()


# --------------------------------------------------------------------------- item 7: all or nothing

def test_an_unwritable_target_is_found_before_the_model_runs(home: Path) -> None:
    write_pair(home / "l.png", home / "r.png")
    (home / "d.png").write_bytes(b"old colour")
    (home / "blocker").write_text("a regular file")
    res = infer("l.png", "r.png", "-o", "d.png", "--raw", "d.pfm", "--confidence", "blocker/conf.png")
    refused_before_running(res, "cannot write --confidence blocker/conf.png: blocker is a file, not a folder")
    assert (home / "d.png").read_bytes() == b"old colour" and not (home / "d.pfm").exists()
    assert "File exists" not in res.stderr                  # item 16: the old message


@pytest.mark.skipif(ROOT, reason="root writes into read-only folders")
def test_a_read_only_folder_is_named_not_a_hidden_temporary(home: Path) -> None:
    write_pair(home / "l.png", home / "r.png")
    (home / "ro").mkdir()
    (home / "ro").chmod(0o555)
    try:
        res = infer("l.png", "r.png", "-o", "ro/d.png")
        refused_before_running(res, "cannot write -o ro/d.png: the folder ro is not writable")
        assert ".tmp" not in res.stderr
    finally:
        (home / "ro").chmod(0o755)


def test_write_together_leaves_the_old_set_when_one_write_fails(tmp_path: Path) -> None:
    tmp_path = tmp_path / "out"
    tmp_path.mkdir()
    a, b = tmp_path / "a.pfm", tmp_path / "b.png"
    a.write_bytes(b"old a")
    b.write_bytes(b"old b")

    def fails(tmp: Path) -> None:
        tmp.write_bytes(b"half")
        raise OSError(28, "No space left on device")

    with pytest.raises(OutputError, match=r"cannot write .*b\.png: No space left on device"):
        write_together([(a, lambda tmp: tmp.write_bytes(b"new a")), (b, fails)])
    assert a.read_bytes() == b"old a" and b.read_bytes() == b"old b"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.pfm", "b.png"]        # no temporaries left
    assert write_together([(a, lambda t: t.write_bytes(b"1")), (b, lambda t: t.write_bytes(b"2"))]) == [a, b]
    assert (a.read_bytes(), b.read_bytes()) == (b"1", b"2")


def test_a_failed_pair_run_keeps_the_previous_outputs(home: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The new --raw is not left behind when the colour map cannot be written (the issue's case)."""
    from litematch_sdk.runtime import result_files as outputs

    write_pair(home / "l.png", home / "r.png")
    assert infer("l.png", "r.png", "-o", "d.png", "--raw", "d.npy").exit_code == 0
    before = snapshot(home)

    def broken(path: Path, *_: object, **__: object) -> None:
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(outputs, "save_image", broken)
    res = infer("l.png", "r.png", "-o", "d.png", "--raw", "d.npy")
    assert res.exit_code == 1 and "cannot write d.png: Input/output error" in res.stderr
    assert snapshot(home) == before


# --------------------------------------------------------------------------- item 16: batch -o a file

def test_a_batch_output_that_is_a_file_fails_once(home: Path) -> None:
    for name in ("a", "b", "c"):
        write_pair(home / "L" / f"{name}.png", home / "R" / f"{name}.png", seed=ord(name))
    (home / "OUT").write_text("not a folder")
    res = infer("--left-dir", "L", "--right-dir", "R", "-o", "OUT")
    refused_before_running(res, "-o OUT is a file, but a batch writes into a folder")
    assert res.stderr.count("OUT") == 1 and "failed:" not in res.stderr


def test_check_writable_messages(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputError, match="is a folder; give a file name"):
        check_writable(tmp_path)
    with pytest.raises(OutputError, match=r"f is a file, not a folder"):
        check_writable(tmp_path / "f" / "deeper" / "x.png")
    check_writable(tmp_path / "new" / "folders" / "x.png")          # created later, fine now
    with pytest.raises(OutputError, match="outputs collide"):
        check_targets([(tmp_path / "x.png", "-o"), (tmp_path / "new" / ".." / "x.png", "--raw")], [],
                      protect_folders=False)


# --------------------------------------------------------------------------- item 12: pairing by stem

def test_glob_batches_pair_by_stem_and_report_the_unmatched(home: Path) -> None:
    for name in ("a", "b", "c"):
        write_pair(home / "left" / f"{name}.png", home / "tmp" / f"{name}.png", seed=ord(name))
    for name in ("a", "c", "d"):
        (home / "right").mkdir(exist_ok=True)
        src = home / "tmp" / f"{name}.png"
        (home / "right" / f"{name}.png").write_bytes(src.read_bytes() if src.exists() else
                                                      (home / "tmp" / "a.png").read_bytes())
    res = CliRunner().invoke(main, ["infer", "--left-glob", "left/*.png", "--right-glob", "right/*.png", "-o", "OUT",
                                    "--random-weights", "--backend", "torch", "--raw", ".npy"])
    assert res.exit_code == 1, res.output
    assert "left/b.png: no right image with the key 'b'" in res.stderr
    assert "right/d.png: no left image with the key 'd'" in res.stderr
    assert "wrote 2 of 4 results to OUT" in res.stdout
    assert sorted(p.name for p in (home / "OUT").iterdir()) == ["a.png", "a_disp.npy", "c.png", "c_disp.npy"]
    # c's outputs come from left/c with right/c (a shifted copy), not from right/d
    disp = np.load(home / "OUT" / "c_disp.npy")
    assert disp.shape == (61, 93)


@pytest.mark.parametrize("left, right, key", [
    ("a_left.png", "a_right.png", "a"), ("0001_L.png", "0001_R.png", "0001"), ("x-l.jpg", "x-r.jpg", "x"),
    ("scene/im0.png", "scene/im1.png", "scene"), ("a.png", "a.png", "a"), ("Left.png", "RIGHT.png", "."),
])
def test_stem_rule(left: str, right: str, key: str) -> None:
    root = Path("data")
    assert stem_key(root / left, root, LEFT_MARKERS) == stem_key(root / right, root, RIGHT_MARKERS) == key


def test_stem_rule_keeps_names_without_a_separator_and_flags_clashes() -> None:
    root = Path(".")
    assert stem_key(Path("imL.png"), root, LEFT_MARKERS) == "imL"
    assert stem_key(Path("ball.png"), root, LEFT_MARKERS) == "ball"         # not "bal" + marker "l"
    with pytest.raises(ValueError, match="several left images have the same pairing key"):
        match_stems([Path("a.png"), Path("a_left.png")], root, [Path("a.png")], root)
    assert glob_root("data/left/*.png") == Path("data/left") and glob_root("**/im0.png") == Path(".")
