from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from litematch_sdk.data.datasets import DATASETS, DatasetError, Kitti2012, Kitti2015, open_dataset, parse_calib
from litematch_sdk.io import save_image, write_kitti_disparity, write_pfm

H, W = 32, 48
RNG = np.random.default_rng(0)


def _views() -> tuple[np.ndarray, np.ndarray]:
    return tuple(RNG.integers(0, 256, (H, W, 3), dtype=np.uint8) for _ in range(2))  # type: ignore[return-value]


def _disp() -> np.ndarray:
    """Positive disparities on the KITTI 1/256 grid, so every format stores them exactly."""
    return (RNG.integers(1, 64 * 256, (H, W)) / 256).astype(np.float32)


def _write_views(left_path: Path, right_path: Path) -> tuple[np.ndarray, np.ndarray]:
    left, right = _views()
    save_image(left_path, left)
    save_image(right_path, right)
    return left, right


def _check(sample, left: np.ndarray, right: np.ndarray, disp: np.ndarray, valid: np.ndarray) -> None:
    assert sample.left.dtype == np.uint8 and np.array_equal(sample.left, left)
    assert np.array_equal(sample.right, right)
    assert sample.disp.dtype == np.float32 and np.array_equal(sample.disp, np.where(valid, disp, 0))
    assert sample.valid.dtype == bool and np.array_equal(sample.valid, valid)


def test_sceneflow(tmp_path: Path) -> None:
    scene = tmp_path / "FlyingThings3D"
    truth = {}
    for frame in ("0007", "0006"):
        left, right = _write_views(scene / f"frames_cleanpass/TRAIN/A/0000/left/{frame}.png",
                                   scene / f"frames_cleanpass/TRAIN/A/0000/right/{frame}.png")
        disp = _disp()
        write_pfm(scene / f"disparity/TRAIN/A/0000/left/{frame}.pfm", disp)
        truth[frame] = (left, right, disp)
    ds = open_dataset("sceneflow", tmp_path)
    assert ds.name == "sceneflow" and len(ds) == 2
    s = ds[0]
    assert s.name == "FlyingThings3D/TRAIN/A/0000/0006" and s.noc is None
    _check(s, *truth["0006"], valid=np.ones((H, W), bool))
    with pytest.raises(DatasetError, match="frames_finalpass"):
        open_dataset("sceneflow", tmp_path, render_pass="final")
    (scene / "disparity/TRAIN/A/0000/left/0007.pfm").unlink()
    with pytest.raises(DatasetError, match="0007.pfm is missing"):
        open_dataset("sceneflow", tmp_path)


@pytest.mark.parametrize("cls", [Kitti2012, Kitti2015])
def test_kitti(tmp_path: Path, cls: type) -> None:
    left_dir, right_dir, occ_dir, noc_dir = (tmp_path / d for d in cls.dirs)
    truth = []
    for i in range(2):
        left, right = _write_views(left_dir / f"00000{i}_10.png", right_dir / f"00000{i}_10.png")
        _write_views(left_dir / f"00000{i}_11.png", right_dir / f"00000{i}_11.png")   # no ground truth
        disp, valid = _disp(), RNG.random((H, W)) < 0.7
        noc = valid & (RNG.random((H, W)) < 0.8)
        write_kitti_disparity(occ_dir / f"00000{i}_10.png", disp, valid)
        write_kitti_disparity(noc_dir / f"00000{i}_10.png", disp, noc)
        truth.append((left, right, disp, valid, noc))
    ds = open_dataset(cls.name, tmp_path)
    assert len(ds) == 2 and [ds[i].name for i in range(2)] == ["000000_10", "000001_10"]
    left, right, disp, valid, noc = truth[1]
    _check(ds[1], left, right, disp, valid)
    assert np.array_equal(ds[1].noc, noc)


def _write_calib(path: Path) -> None:
    path.write_text("cam0=[3997.684 0 1176.728; 0 3997.684 1011.728; 0 0 1]\n"
                    "cam1=[3997.684 0 1307.839; 0 3997.684 1011.728; 0 0 1]\n"
                    "doffs=131.111\nbaseline=193.001\nwidth=48\nheight=32\nndisp=280\nisint=0\n")


def _mask255(valid_noc: np.ndarray) -> np.ndarray:
    return np.where(valid_noc, 255, 128).astype(np.uint8)


def test_middlebury_2014_and_middeval3(tmp_path: Path) -> None:
    scene = tmp_path / "Adirondack-perfect"
    left, right = _write_views(scene / "im0.png", scene / "im1.png")
    disp = _disp()
    disp[:4] = np.inf                                   # Middlebury marks unknown disparity with inf
    write_pfm(scene / "disp0.pfm", disp)
    _write_calib(scene / "calib.txt")
    eval3 = tmp_path / "trainingF" / "Motorcycle"       # MiddEval3: disp0GT.pfm and mask0nocc.png
    _write_views(eval3 / "im0.png", eval3 / "im1.png")
    write_pfm(eval3 / "disp0GT.pfm", _disp())
    nocc = RNG.random((H, W)) < 0.5
    save_image(eval3 / "mask0nocc.png", _mask255(nocc))
    ds = open_dataset("Middlebury", tmp_path)
    assert [ds[i].name for i in range(len(ds))] == ["Adirondack-perfect", "trainingF/Motorcycle"]
    valid = np.isfinite(disp)
    _check(ds[0], left, right, disp, valid)
    assert ds[0].noc is None and np.array_equal(ds[1].noc, nocc)
    calib = ds.calib(0)
    assert calib["ndisp"] == 280 and isinstance(calib["ndisp"], int)
    assert calib["baseline"] == pytest.approx(193.001) and calib["fx"] == pytest.approx(3997.684)
    assert calib["cam1"][0, 2] == pytest.approx(1307.839) and calib["cam0"].shape == (3, 3)
    with pytest.raises(DatasetError, match="calib.txt is missing"):
        ds.calib(1)


def test_parse_calib_keeps_text_values(tmp_path: Path) -> None:
    (tmp_path / "calib.txt").write_text("ndisp=64\nvmin=6.5\nnote=synthetic\n\n")
    assert parse_calib(tmp_path / "calib.txt") == {"ndisp": 64, "vmin": 6.5, "note": "synthetic"}


def test_eth3d(tmp_path: Path) -> None:
    truth = []
    for scene in ("delivery_area_1l", "playground_1s"):
        d = tmp_path / "two_view_training" / scene
        left, right = _write_views(d / "im0.png", d / "im1.png")
        disp = _disp()
        disp[RNG.random((H, W)) < 0.2] = np.inf
        write_pfm(d / "disp0GT.pfm", disp)
        nocc = RNG.random((H, W)) < 0.6
        save_image(d / "mask0nocc.png", _mask255(nocc))
        truth.append((left, right, disp, nocc))
    ds = open_dataset("eth3d", tmp_path / "two_view_training")
    assert len(ds) == 2 and ds[1].name == "playground_1s"
    left, right, disp, nocc = truth[1]
    valid = np.isfinite(disp)
    _check(ds[1], left, right, disp, valid)
    assert np.array_equal(ds[1].noc, nocc & valid)


def test_drivingstereo(tmp_path: Path) -> None:
    base = tmp_path / "sunny"
    truth = []
    for name in ("2018-10-19-09-30-39_001", "2018-10-19-09-30-39_002"):
        left, right = _write_views(base / f"left-image-full-size/{name}.png",
                                   base / f"right-image-full-size/{name}.jpg")
        disp, valid = _disp(), RNG.random((H, W)) < 0.5
        write_kitti_disparity(base / f"disparity-map-full-size/{name}.png", disp, valid)
        truth.append((left, right, disp, valid))
    ds = open_dataset("drivingstereo", tmp_path)
    assert len(ds) == 2 and ds[0].name == "sunny/2018-10-19-09-30-39_001"
    left, right, disp, valid = truth[0]
    s = ds[0]
    assert np.array_equal(s.left, left) and s.right.shape == (H, W, 3)   # right view is a lossy JPEG
    assert np.array_equal(s.valid, valid) and np.array_equal(s.disp, np.where(valid, disp, 0))
    (base / "right-image-full-size/2018-10-19-09-30-39_002.jpg").unlink()
    with pytest.raises(DatasetError, match=r"no 2018-10-19-09-30-39_002\{\.png,\.jpg,\.jpeg\}"):
        open_dataset("drivingstereo", tmp_path)


def test_open_dataset_errors(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="unknown dataset 'kitti'; choose one of sceneflow, kitti2012"):
        open_dataset("kitti", tmp_path)
    with pytest.raises(DatasetError, match="is not a directory"):
        open_dataset("eth3d", tmp_path / "missing")
    for name, cls in DATASETS.items():
        with pytest.raises(DatasetError, match="no .* stereo pairs found") as err:
            open_dataset(name, tmp_path)
        assert cls.layout in str(err.value)
    assert "disp_occ_0" in Kitti2015.layout and "colored_0" in Kitti2012.layout


def _folder(root: Path, n: int = 3, gt: str = ".pfm", names: tuple[str, str] = ("{k}_left", "{k}_right")) -> list:
    """`n` pairs in the folder layout; returns (left, right, disp, valid) per pair, sorted by key."""
    out = []
    for i in range(n):
        key = f"p{i}"
        left, right = _write_views(root / "left" / f"{names[0].format(k=key)}.png",
                                   root / "right" / f"{names[1].format(k=key)}.png")
        disp, valid = _disp(), RNG.random((H, W)) > 0.2
        (root / "disp").mkdir(exist_ok=True)
        if gt == ".png":
            write_kitti_disparity(root / "disp" / f"{key}.png", disp, valid)
        elif gt == ".npy":
            np.save(root / "disp" / f"{key}_disp.npy", np.where(valid, disp, np.inf))
        else:
            write_pfm(root / "disp" / f"{key}.pfm", np.where(valid, disp, np.inf))
        out.append((left, right, disp, valid))
    return out


@pytest.mark.parametrize("gt", [".pfm", ".npy", ".png"])
def test_folder_of_your_own_pairs(tmp_path: Path, gt: str) -> None:
    want = _folder(tmp_path, gt=gt)
    ds = open_dataset("folder", tmp_path)
    assert [p.name for p in ds.pairs] == ["p0", "p1", "p2"]
    for i, (left, right, disp, valid) in enumerate(want):
        _check(ds[i], left, right, disp, valid)
        assert ds[i].noc is None


def test_folder_same_names_and_a_mask(tmp_path: Path) -> None:
    (left, right, disp, valid), = _folder(tmp_path, 1, names=("{k}", "{k}"))
    mask = np.zeros((H, W), np.uint8)
    mask[:, : W // 2] = 255
    save_image(tmp_path / "mask" / "p0_mask.png", np.stack([mask] * 3, -1))
    s = open_dataset("folder", tmp_path)[0]
    _check(s, left, right, disp, valid & (mask > 0))


def test_folder_errors_name_the_file_and_the_fix(tmp_path: Path) -> None:
    _folder(tmp_path)
    (tmp_path / "disp" / "p1.pfm").unlink()
    with pytest.raises(DatasetError, match=r"no ground truth in .*disp for 1 pair\(s\): p1; add disp/<key>"):
        open_dataset("folder", tmp_path)
    write_pfm(tmp_path / "disp" / "p1.pfm", np.ones((H, W + 1), np.float32))
    with pytest.raises(DatasetError, match=r"pair 'p1': its files differ in size .*p1.pfm 32x49"):
        open_dataset("folder", tmp_path)
    for bad, what in ((np.nan, "NaN or negative"), (-1.0, "NaN or negative"), (0.0, "no pixel has ground truth")):
        write_pfm(tmp_path / "disp" / "p1.pfm", np.full((H, W), bad, np.float32))
        with pytest.raises(DatasetError, match=what):
            open_dataset("folder", tmp_path)
    write_pfm(tmp_path / "disp" / "p1.pfm", np.ones((H, W), np.float32))
    save_image(tmp_path / "left" / "p3_left.png", _views()[0])
    with pytest.raises(DatasetError, match=r"1 image\(s\) without a partner: .*p3_left.png: no right image"):
        open_dataset("folder", tmp_path)
    (tmp_path / "left" / "p3_left.png").unlink()
    assert len(open_dataset("folder", tmp_path)) == 3
