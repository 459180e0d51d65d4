"""One precision vocabulary: "auto", "bf16", "f16", "f32".

Every entry point (`StereoMatcher`, `TrainConfig`, `litematch bench`, the CLI's ``--precision``)
accepts the aliases fp32 / float32, fp16 / float16 and bfloat16, and everything the SDK reports
(result metadata, ``/v1/models``, bench rows, ``info``) uses the spellings above. The ONNX metadata
field ``precision`` keeps the file format's own "fp32" / "fp16" (`litematch_sdk.core.onnx_meta`);
`canonical` reads it.

What "auto" means is each runtime's own choice, resolved where the runtime is (torch's and
onnxruntime's backend classes, `litematch_sdk.backends.openvino_backend.resolve_precision`, and for
training `litematch_sdk.training.train.resolve_precision`): the fastest precision that keeps the
accuracy contract (`CONTRACT_MEAN_PX`). For inference that is f32 in every runtime: torch and OpenVINO
compute in f32, onnxruntime in its graph's precision.
bf16 is opt-in (``precision="bf16"``): on the shipped weights it misses the contract (`BF16_MEASURED`),
so it is never chosen for the caller. Training's "auto" is bf16 where the device runs it natively (else
f32): a training step has no disparity contract, and bf16 halves its time.
"""
from __future__ import annotations

AUTO = "auto"
#: The spellings the SDK reports.
PRECISIONS = (AUTO, "bf16", "f16", "f32")
#: Other spellings accepted on the way in.
ALIASES = {"fp32": "f32", "float32": "f32", "fp16": "f16", "float16": "f16", "half": "f16", "bfloat16": "bf16"}
#: The accuracy contract of a reduced precision against f32 on the same backend (issue 12, tests/test_precision.py):
#: mean |delta d| at most this many pixels.
CONTRACT_MEAN_PX = 0.02
#: bf16 against f32 on the same backend, mean |delta d| in px, measured on the shipped base v5 weights on a
#: Sapphire Rapids Xeon (AMX) by ``benchmarks/precision_contract.py --model base --backend openvino|torch``:
#: the bundled pair and the real Middlebury pair at a 256-px side, the 16 held-out synthetic pairs at 256x512
#: (docs/precision.md; v4 measured 0.069 / 0.157 / 0.077 and 0.037 / 0.067 / 0.066).
BF16_MEASURED = {"openvino": {"bundled": 0.069, "middlebury": 0.138, "heldout": 0.094},
                 "torch": {"bundled": 0.032, "middlebury": 0.042, "heldout": 0.061}}


def precision_note(runtime: str, precision: str) -> str | None:
    """What a result of `runtime` run in reduced `precision` says (None for f32): that it is outside the
    accuracy contract, with the worst error measured on the shipped weights where there is one."""
    if precision == "f32":
        return None
    measured = BF16_MEASURED.get(runtime, {}) if precision == "bf16" else {}
    if not measured:
        return (f"{precision} is opt-in and not verified against the {CONTRACT_MEAN_PX} px contract on trained "
                "weights; precision='f32' (auto) is")
    return (f"{precision} is opt-in: on the shipped v5 weights it moved disparities by up to "
            f"{max(measured.values())} px mean against f32 (contract: {CONTRACT_MEAN_PX} px); "
            "precision='f32' (auto) meets it")


def canonical(precision: str) -> str:
    """`precision` in the SDK's spelling; a ValueError names the accepted ones."""
    key = str(precision).strip().lower()
    key = ALIASES.get(key, key)
    if key not in PRECISIONS:
        raise ValueError(f"unknown precision {precision!r}; use one of {', '.join(PRECISIONS)} "
                         "(fp32 and fp16 are accepted as f32 and f16)")
    return key


def accepted() -> tuple[str, ...]:
    """Every spelling accepted on the way in (the CLI's choices)."""
    return (*PRECISIONS, *ALIASES)
