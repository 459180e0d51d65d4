"""`litematch data middlebury`: the real pair the docs evaluate on, written where `litematch eval
--dataset middlebury` reads it, with the ground truth and calibration of the quarter-size copy."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from litematch_sdk.cli import main
from litematch_sdk.data.datasets import Middlebury


def test_middlebury_writes_a_scene_the_reader_opens(tmp_path: Path) -> None:
    pytest.importorskip("skimage", reason="the pair ships inside scikit-image's wheel")
    result = CliRunner().invoke(main, ["data", "middlebury", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert f"wrote {tmp_path / 'Motorcycle-quarter'}: 741x500" in result.output
    data = Middlebury(tmp_path)
    sample = data[0]
    assert len(data) == 1 and sample.left.shape == sample.right.shape == (500, 741, 3)
    gt = sample.disp[sample.valid]
    assert 0.5 < sample.valid.mean() < 1 and 6.5 < gt.min() < gt.max() < 61     # ground truth 7-60 px
    calib = data.calib(0)
    assert calib["width"] == 741 and calib["height"] == 500
    assert np.isclose(calib["doffs"], 31.086) and np.isclose(calib["baseline"], 193.001)


def test_middlebury_without_scikit_image_names_the_install(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "skimage.data", None)          # import fails as if not installed
    result = CliRunner().invoke(main, ["data", "middlebury", "--out", str(tmp_path)])
    assert result.exit_code == 1 and "pip install scikit-image" in result.output
    assert not (tmp_path / "Motorcycle-quarter").exists()
