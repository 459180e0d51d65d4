"""One precision vocabulary: "auto", "bf16", "f16", "f32".

Every entry point (`StereoMatcher`, `TrainConfig`, `litematch bench`, the CLI's ``--precision``)
accepts the aliases fp32 / float32, fp16 / float16 and bfloat16, and everything the SDK reports
(result metadata, ``/v1/models``, bench rows, ``info``) uses the spellings above. The ONNX metadata
field ``precision`` keeps the file format's own "fp32" / "fp16" (`litematch_sdk.core.onnx_meta`);
`canonical` reads it.

What "auto" means is each runtime's own choice, resolved where the runtime is (`RESOLVERS` names
them): torch computes in f32, onnxruntime in its graph's precision, OpenVINO in bf16 where the CPU
has it natively (else f32), and training in bf16 where the device runs it natively (else f32).
"""
from __future__ import annotations

AUTO = "auto"
#: The spellings the SDK reports.
PRECISIONS = (AUTO, "bf16", "f16", "f32")
#: Other spellings accepted on the way in.
ALIASES = {"fp32": "f32", "float32": "f32", "fp16": "f16", "float16": "f16", "half": "f16", "bfloat16": "bf16"}
#: Where each runtime resolves "auto" (module:function), for readers of this module.
RESOLVERS = {
    "torch": "litematch_sdk.backends.torch_backend:TorchBackend (auto = f32)",
    "onnxruntime": "litematch_sdk.backends.ort_backend:OrtBackend (auto = the graph's precision)",
    "openvino": "litematch_sdk.backends.openvino_backend:resolve_precision",
    "train": "litematch_sdk.training.train:resolve_precision",
}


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
