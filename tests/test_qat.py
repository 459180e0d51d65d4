"""The int8 fake quantisation of `litematch_sdk.training.qat` on the tiny model:
which convolutions each scope quantises, calibration, and that the export mode computes what the
fake-quantize mode does (torch's ops only; the graph export itself is benchmarks/qat_int8.py's)."""
from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")

from helpers import tiny_model  # noqa: E402
from litematch_sdk.training import qat  # noqa: E402


def _pair(seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    left = torch.rand(1, 3, 64, 96, generator=g) * 255
    return left, torch.roll(left, -3, dims=-1)


def test_scopes_pick_convolutions():
    names = {s: qat.prepare(tiny_model(), s) for s in qat.SCOPES}
    assert set(names["encoders"]) < set(names["no-cost"]) < set(names["all"])
    assert all(n.startswith(qat.ENCODERS) for n in names["encoders"])
    assert not any(n.startswith(qat.SENSITIVE) for n in names["no-cost"])
    with pytest.raises(ValueError, match="unknown scope"):
        qat.in_scope("e1.stem.down1", "most")


def test_calibrated_model_is_close_and_export_mode_matches():
    torch.manual_seed(0)
    model = tiny_model().eval()
    student = tiny_model().eval()
    qat.prepare(student, "all")
    with torch.no_grad():
        ref = model.infer(*_pair())[0]
        assert torch.equal(student.infer(*_pair())[0], ref)           # float until calibrated
        qat.calibrate(student, [_pair(1), _pair(2)])
        fake = student.infer(*_pair())[0]
        qat.freeze(student)
        exported = student.infer(*_pair())[0]
    assert not torch.equal(fake, ref)
    assert (fake - ref).abs().mean() < 1.0                              # 8 bits: close, not equal
    torch.testing.assert_close(exported, fake, rtol=0, atol=1e-4)
    for conv in qat.qconvs(student):
        assert 0 <= int(conv.act.zero_point) <= 255 and float(conv.act.scale) > 0
