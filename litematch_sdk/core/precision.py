"""One precision vocabulary: "auto", "bf16", "f16", "f32".

Every entry point (`StereoMatcher`, `TrainConfig`, `litematch bench`, the CLI's ``--precision``)
accepts the aliases fp32 / float32, fp16 / float16 and bfloat16, and everything the SDK reports
(result metadata, ``/v1/models``, bench rows, ``info``) uses the spellings above. The ONNX metadata
field ``precision`` keeps the file format's own "fp32" / "fp16" (`litematch_sdk.core.onnx_meta`);
`canonical` reads it.

What "auto" means for inference is the fastest (backend, precision) within the accuracy contract
(`CONTRACT`: EPE, Bad-1, Bad-2 and D1 against ground truth barely move against the same graph in f32)
on the CPU's class (`cpu_class`), as measured by ``benchmarks/precision_contract.py`` and recorded per
class in `AUTO_BY_CPU_CLASS` (`auto_choice`), which the backend registry's ``backend="auto"`` and each
runtime's auto follow (the opening plan, `litematch_sdk.backends.planning`, and
`litematch_sdk.backends.openvino_backend.resolve_precision`). On every class measured so far that is
f32: torch and OpenVINO compute in f32, onnxruntime in its graph's precision. bf16 is opt-in
(``precision="bf16"``); its f32 fidelity on the shipped weights (`BF16_MEASURED`) is what its results'
`precision_note` quotes.
Training's "auto" is bf16 where the device runs it natively (else f32): a training step has no
disparity contract, and bf16 halves its time.
"""
from __future__ import annotations

from dataclasses import dataclass

from .hardware import cpu_flags

AUTO = "auto"
#: The spellings the SDK reports.
PRECISIONS = (AUTO, "bf16", "f16", "f32")
#: Other spellings accepted on the way in.
ALIASES = {"fp32": "f32", "float32": "f32", "fp16": "f16", "float16": "f16", "half": "f16", "bfloat16": "bf16"}
#: The f32 fidelity a reduced precision was first held to (mean |delta d| against f32 on the same backend, at
#: most this many pixels; tests/test_precision.py), still reported beside the accuracy contract.
CONTRACT_MEAN_PX = 0.02
#: bf16 against f32 on the same backend, mean |delta d| in px, measured on the shipped base v5 weights on a
#: Sapphire Rapids Xeon (AMX) by ``benchmarks/precision_contract.py --model base --backend openvino|torch``:
#: the bundled pair and the real Middlebury pair at a 256-px side, the 16 held-out synthetic pairs at 256x512
#: (docs/precision.md; v4 measured 0.069 / 0.157 / 0.077 and 0.037 / 0.067 / 0.066).
BF16_MEASURED = {"openvino": {"bundled": 0.069, "middlebury": 0.138, "heldout": 0.094},
                 "torch": {"bundled": 0.032, "middlebury": 0.042, "heldout": 0.061}}
#: The accuracy contract (`benchmarks/precision_contract.py`): against the same graph in f32, on the
#: held-out synthetic set and the real pair, EPE (px) and Bad-1, Bad-2, D1 (points) against ground truth
#: move by at most this much, and no pixel of the bundled sample becomes non-finite.
CONTRACT = {"epe": 0.03, "bad1": 0.3, "bad2": 0.3, "d1": 0.3}
#: CPU classes, the first whose flag this CPU reports (`cpu_class`): what decides which reduced
#: precisions run natively (bf16 on AMX / AVX512-BF16, int8 dot products on VNNI).
CPU_CLASSES = (("amx", "amx_bf16"), ("avx512-bf16", "avx512_bf16"), ("avx512-vnni", "avx512_vnni"),
               ("avx512", "avx512f"), ("avx2", "avx2"))
#: Flags that mean each reduced float precision runs natively (else it is emulated or falls back to f32).
NATIVE_FLAGS = {"bf16": ("amx_bf16", "avx512_bf16"), "f16": ("amx_fp16", "avx512_fp16")}


def cpu_class(flags: frozenset[str] | None = None) -> str:
    """This CPU's class in `CPU_CLASSES` (or "generic"), from `flags` (default: /proc/cpuinfo's)."""
    flags = cpu_flags() if flags is None else flags
    return next((name for name, flag in CPU_CLASSES if flag in flags), "generic")


def native(precision: str, flags: frozenset[str] | None = None) -> bool:
    """Whether this CPU computes `precision` natively (f32 and int8 always do)."""
    flags = cpu_flags() if flags is None else flags
    return any(f in flags for f in NATIVE_FLAGS.get(precision, ())) or precision not in NATIVE_FLAGS


def precision_note(runtime: str, precision: str) -> str | None:
    """What a result of `runtime` run in reduced `precision` says (None for f32): that it is opt-in, with
    the worst f32-fidelity error measured on the shipped weights where there is one."""
    if precision == "f32":
        return None
    measured = BF16_MEASURED.get(runtime, {}) if precision == "bf16" else {}
    if not measured:
        return (f"{precision} is opt-in and not verified against the accuracy contract on trained weights "
                "(benchmarks/precision_contract.py); precision='auto' runs what is")
    return (f"{precision} is opt-in: on the shipped v5 weights it moved disparities by up to "
            f"{max(measured.values())} px mean against f32 (its fidelity figure; {CONTRACT_MEAN_PX} px was asked), "
            "and benchmarks/precision_contract.py has not found it within the accuracy contract; "
            "precision='auto' runs what it did find")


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


@dataclass(frozen=True)
class AutoChoice:
    """What ``backend="auto"`` with ``precision="auto"`` runs on one CPU class, and what measured it."""

    backend: str
    precision: str
    x_onnxruntime_f32: float | None   # its speed against onnxruntime f32 in the measuring run (None: not timed)
    command: str                      # the command that measured it
    table: str                        # the results file that command wrote (repository path)


#: The fastest (backend, precision) within `CONTRACT` per CPU class (`cpu_class`): the opening plan and
#: OpenVINO's auto read it, and the backend registry's row order (`auto_backend`) must pick its backend; a class not
#: listed runs `DEFAULT_AUTO`.
#: Re-measure with the row's command before changing a row (tests/test_precision_contract.py reads its table).
AUTO_BY_CPU_CLASS: dict[str, AutoChoice] = {
    # AMD EPYC, 2 threads, under load (1-minute load 6.6): bf16 and f16 are not native there, and the best
    # int8 graph (NNCF, encoders only; 1.79x) is out of contract on the synthetic set (docs/int8.md).
    "avx2": AutoChoice("openvino", "f32", 1.62,
                       "python benchmarks/precision_contract.py --backend all --precision bf16,f16,int8 "
                       "--int8-graph runs/int8/ov-encoders/litematch-base-synth-v5-int8-encoders.xml "
                       "--speed-size 384x1248 --rounds 3",
                       "docs/results/precision-contract-avx2-2026-12-23.json"),
}
#: A class nobody measured: OpenVINO (the registry's first CPU row) in f32, the reference of every contract.
DEFAULT_AUTO = AutoChoice("openvino", "f32", None, "", "")


def auto_choice(klass: str | None = None) -> AutoChoice:
    """The `AUTO_BY_CPU_CLASS` row of CPU class `klass` (default: this CPU's), else `DEFAULT_AUTO`."""
    return AUTO_BY_CPU_CLASS.get(cpu_class() if klass is None else klass, DEFAULT_AUTO)
