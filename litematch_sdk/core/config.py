"""The single source of truth for every model fact both backends need.

Normalisation, padding multiple, maximum disparity and the two variants (paper
Table S1) are defined here once; the torch model, the exporter (which writes them
into the ONNX graph's metadata) and the onnxruntime backend all read them from here.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

#: Input images are RGB, float32 in 0..255; the model maps them to [-1, 1] itself.
INPUT_RANGE = (0.0, 255.0)
INPUT_COLOR_ORDER = "RGB"
NORM_MEAN = 127.5
NORM_STD = 127.5
#: An image or network size, (height, width) in pixels.
Size = tuple[int, int]
#: H and W given to the network must be multiples of this (1/16 scale of the decoder, x2 margin).
PAD_MULTIPLE = 32
#: Smallest padded side the network accepts.
MIN_SIDE = 32
#: Disparity sign and unit of every output: positive pixels, x_right = x_left - d.
DISPARITY_CONVENTION = "positive pixels at input resolution; x_right = x_left - disparity"

VARIANTS = ("base", "ir")
#: How D0 and D2 are read out of the cost volumes (the figure's "Argmax()", docs/architecture.md item 7):
#: "subbin", the arg-max bin plus a three-point parabola fit of the logits around it; "softargmax",
#: the expectation under Softmax_d, which the v3 starters were trained with.
READOUTS = ("subbin", "softargmax")
#: CVC loss targets Y (`losses.cvc_target_volume`): the paper's one-hot of the quantised bin, or a
#: two-hot at the two bins around the ground truth (`litematch train --cvc-target`).
CVC_TARGETS = ("onehot", "twohot")
#: The IR head's two forms: "raft", RAFT-Stereo's multi-level update block at hidden 128 (the size
#: Table 3 and Table S1 price), and "gated", the light head of the v3 checkpoints (kept
#: only while a shipped checkpoint uses it).
IR_HEADS = ("raft", "gated")
#: IR iterations run (the graph unrolls them, training backpropagates through them): 4 by default
#: (supplement Table S3: converged at 4), up to the 32 that Table S3 reports.
MAX_IR_ITERS = 32
#: Values a STORED config (checkpoint, manifest entry, graph metadata) takes for a key it lacks: the
#: behaviour the SDK had before the key existed, so every file written before keeps its meaning.
#: A config built in code takes the dataclass default instead (the new behaviour).
#: - ir_head: the v3 checkpoints predate the RAFT-sized head and carry the gated one.
#: - e_corr: every checkpoint before the figure's E_corr existed has the convolutional one.
#: - readout: the v3 checkpoints read D0/D2 out by soft-argmax (the sub-bin arg-max came with v4).
LEGACY_VALUES: dict[str, Any] = {"ir_head": "gated", "e_corr": "conv", "readout": "softargmax"}
#: E_corr's two forms: "conv", RAFT's motion encoder average-pooled to 1/8 and 1/16 (the shipped
#: checkpoints, and the default: the base model is trained on it), and "transformer", the figure's
#: convolution block then transformer blocks at 1/4, 1/8, 1/16 (opt-in, `E_CORR_TRANSFORMER`).
E_CORR_FORMS = ("conv", "transformer")
#: The full-resolution refinement stage after the upsampling (ours, beyond the paper;
#: `model/fullres_refinement.py`): "none" (the paper's network) or "local" (a local cost slice of
#: shallow full-resolution features around the upsampled disparity, a residual and a confidence).
FULLRES_FORMS = ("none", "local")
#: The IR head's conventions (docs/architecture.md, "IR conventions"): each field's first value is the
#: shipped starters' behaviour (the default), the other RAFT-Stereo's, so a RAFT-style update block runs
#: as it was trained. Gate: our selective gate on dD, or none (D_{t+1} = D_t + dD). Mask: a residual on
#: the base model's logits M, or the head's own (the base mask is then not computed). Motion input:
#: disparity / bins, or raw 1/4-resolution pixels. Flow channels: 1 (disparity) or 2 (RAFT's flow with a
#: zero vertical part). Activation of the motion encoder, dD head and mask head.
IR_CONVENTIONS: dict[str, tuple[Any, ...]] = {
    "ir_gate": ("selective", "none"), "ir_mask": ("residual", "own"), "ir_motion_input": ("normalized", "raw"),
    "ir_flow_channels": (1, 2), "ir_activation": ("leaky_relu", "relu"), "ir_align_corners": (False, True)}
#: Fields that may be 0 (every other whole-number field must be >= 1).
ZERO_ALLOWED = ("ir_context_blocks",)
#: Largest channel width and maximum disparity a config may ask for: far above the paper's
#: (96 channels, 192 px), low enough that a typo cannot ask for terabytes.
MAX_WIDTH = 4096
MAX_MAX_DISP = 1024
#: The encoders' two stride-2 stems fix the cost volume at 1/4 resolution (section 3.1).
DOWNSAMPLE = 4


@dataclass(frozen=True)
class LiteMatchConfig:
    """Every hyper-parameter of LiteMatch (sections 3.1-3.3). Checkpoints carry it."""

    variant: str = "base"
    max_disp: int = 192              # at full resolution
    downsample: int = 4              # cost volume resolution 1/4 -> 48 bins
    readout: str = "subbin"          # D0/D2 from C0/C2: one of READOUTS
    # Cross-view correspondence encoder E1 (eqs. 1-4)
    stem_dims: tuple[int, int] = (32, 64)
    feat_dim: int = 96
    e1_blocks: int = 3
    e1_heads: int = 4
    ffn_expansion: float = 2.66
    # High-frequency encoder E2 (eqs. 5-6)
    e2_stem_dims: tuple[int, int] = (24, 48)
    # Cost-volume refinement (eq. 9): phi_1..phi_5 over [C_{n-1}, f_L4], one set per step n
    cost_refine_steps: int = 2
    cost_refine_layers: int = 5
    cost_refine_hidden: int = 80
    # Non-iterative refinement (eqs. 10-11)
    refine_dims: tuple[int, int, int] = (64, 96, 128)
    refine_blocks: tuple[int, int, int] = (1, 1, 4)
    refine_heads: tuple[int, int, int] = (2, 4, 4)
    decoder_blocks: tuple[int, int, int] = (2, 1, 1)   # at 1/16, 1/8, 1/4
    # E_corr, a light RAFT motion encoder (eq. 10): cost convs (1x1, 3x3), disparity convs
    # (7x7, 3x3), a 1x1 projection of f_L4, fused by a 3x3 conv to corr_dim channels
    corr_cost_dims: tuple[int, int] = (64, 64)
    corr_disp_dims: tuple[int, int] = (16, 16)
    corr_feat_dim: int = 32
    corr_dim: int = 64
    # e_corr = "transformer": the motion block above (its output corr_level_dims[0]) feeds one
    # transformer block per level at corr_level_dims, each projected 1x1 to refine_dims so Psi
    # fuses 2C -> C as the figure labels it
    e_corr: str = "conv"
    corr_level_dims: tuple[int, int, int] = (16, 32, 48)
    # Iterative refinement head (eq. 12): context once per image outside the loop, a multi-level
    # ConvGRU update per iteration. Defaults: RAFT-Stereo's evaluation sizes (hidden 128 at 1/4, 1/8,
    # 1/16; 4 lookup levels of radius 4; motion encoder 64/64 -> 128); the v3 checkpoints store
    # their own (gated head, hidden 16/32/64, a 32/128/280 residual context pyramid, 2 levels).
    ir_head: str = "raft"
    ir_hidden_dims: tuple[int, int, int] = (128, 128, 128)      # at 1/4, 1/8, 1/16
    ir_context_dims: tuple[int, int, int] = (128, 128, 128)
    ir_context_blocks: tuple[int, int, int] = (0, 0, 0)
    ir_motion_cost_dims: tuple[int, int] = (64, 64)
    ir_motion_disp_dims: tuple[int, int] = (64, 64)
    ir_motion_dim: int = 128
    ir_corr_radius: int = 4
    ir_corr_levels: int = 4
    ir_iters: int = 4
    # Full-resolution refinement (ours, not the paper's): form, offsets +-R px, (feature, hidden) widths
    fullres: str = "none"
    fullres_radius: int = 4
    fullres_dims: tuple[int, int] = (16, 24)
    # IR conventions (`IR_CONVENTIONS`; the defaults are the shipped starters')
    ir_gate: str = "selective"
    ir_mask: str = "residual"
    ir_motion_input: str = "normalized"
    ir_flow_channels: int = 1
    ir_activation: str = "leaky_relu"
    ir_align_corners: bool = False

    def __post_init__(self) -> None:
        errors = config_errors(self)
        if errors:
            raise ValueError(f"invalid LiteMatch config: {'; '.join(errors)}")

    @property
    def disp_bins(self) -> int:
        """Number of disparity hypotheses in the 1/4-resolution cost volume."""
        return self.max_disp // self.downsample

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "LiteMatchConfig":
        """A stored config; a key it lacks takes its `LEGACY_VALUES` value (else the default)."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown LiteMatch config keys {unknown}; this SDK knows {sorted(names)}")
        kw = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        return cls(**{**LEGACY_VALUES, **kw})


def check_iters(iters: Any) -> int:
    """`iters` as an IR iteration count in 1..`MAX_IR_ITERS`, or a ValueError saying so."""
    if isinstance(iters, bool) or not isinstance(iters, int) or not 1 <= iters <= MAX_IR_ITERS:
        raise ValueError(f"iters must be >= 1 and at most {MAX_IR_ITERS}, a whole number (default 4; supplement "
                         f"Table S3 goes to {MAX_IR_ITERS}), got {iters!r}")
    return iters


def _field_error(name: str, value: Any, kind: Any) -> str | None:
    """What is wrong with one field's value given its annotation (int, float, str, tuple[int, ...])."""
    limit = MAX_WIDTH if name.endswith(("_dim", "_dims", "_hidden")) else None
    if kind == "bool":
        return None if isinstance(value, bool) else f"{name} must be true or false, got {value!r}"
    if kind == "str":
        return None if isinstance(value, str) else f"{name} must be a string, got {value!r}"
    if kind == "float":
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and 0 < value < float("inf")
        return None if ok else f"{name} must be a positive number, got {value!r}"
    items, length = (value, kind.count("int")) if kind.startswith("tuple") else ((value,), None)
    if length is not None and not (isinstance(value, tuple) and len(value) == length):
        return f"{name} must be a list of {length} whole numbers, got {value!r}"
    what = "a whole number" if length is None else "whole numbers"
    for v in items:
        low = 0 if name in ZERO_ALLOWED else 1
        if isinstance(v, bool) or not isinstance(v, int) or v < low:
            return f"{name} must be {what} >= {low}, got {value!r}"
        if limit is not None and v > limit:
            return f"{name} must be {what} of at most {limit} channels, got {value!r}"
    return None


def config_errors(cfg: "LiteMatchConfig") -> list[str]:
    """Every problem of `cfg`, each naming its field (empty when the config is valid)."""
    errors = [e for f in dataclasses.fields(cfg) if (e := _field_error(f.name, getattr(cfg, f.name), f.type))]
    if errors:
        return errors
    if cfg.variant not in VARIANTS:
        errors.append(f"variant must be one of {', '.join(VARIANTS)}, got {cfg.variant!r}")
    if cfg.readout not in READOUTS:
        errors.append(f"readout must be one of {', '.join(READOUTS)}, got {cfg.readout!r}")
    if cfg.e_corr not in E_CORR_FORMS:
        errors.append(f"e_corr must be one of {', '.join(E_CORR_FORMS)}, got {cfg.e_corr!r}")
    if any(d % 16 for d in cfg.corr_level_dims):
        errors.append(f"corr_level_dims must be multiples of 16 (one attention head per 16 channels), "
                      f"got {cfg.corr_level_dims}")
    if cfg.ir_head not in IR_HEADS:
        errors.append(f"ir_head must be one of {', '.join(IR_HEADS)}, got {cfg.ir_head!r}")
    if cfg.fullres not in FULLRES_FORMS:
        errors.append(f"fullres must be one of {', '.join(FULLRES_FORMS)}, got {cfg.fullres!r}")
    errors += [f"{k} must be one of {', '.join(map(str, v))}, got {getattr(cfg, k)!r}"
               for k, v in IR_CONVENTIONS.items() if getattr(cfg, k) not in v]
    if cfg.downsample != DOWNSAMPLE:
        errors.append(f"downsample must be {DOWNSAMPLE} (the encoders reach 1/4 resolution), got {cfg.downsample}")
    if cfg.max_disp % DOWNSAMPLE or cfg.max_disp > MAX_MAX_DISP:
        errors.append(f"max_disp must be a multiple of {DOWNSAMPLE} up to {MAX_MAX_DISP} px, got {cfg.max_disp}")
    if cfg.feat_dim % cfg.e1_heads:
        errors.append(f"e1_heads ({cfg.e1_heads}) must divide feat_dim ({cfg.feat_dim})")
    if any(d % h for d, h in zip(cfg.refine_dims, cfg.refine_heads)):
        errors.append(f"each of refine_heads {cfg.refine_heads} must divide its refine_dims {cfg.refine_dims}")
    if cfg.ir_iters > MAX_IR_ITERS:
        errors.append(f"ir_iters must be at most {MAX_IR_ITERS}, got {cfg.ir_iters}")
    return errors


#: The fields of the figure's E_corr (eq. 10): a slimmer motion block (cost 32/32,
#: disparity 8/8, f_L4 16 -> 16 channels) before the transformer pyramid, 0.10M with its
#: projections (Table 4: 0.11M).
E_CORR_TRANSFORMER: dict[str, Any] = {"e_corr": "transformer", "corr_cost_dims": (32, 32),
                                      "corr_disp_dims": (8, 8), "corr_feat_dim": 16}


def variant_config(variant: str, iters: int | None = None, e_corr: str = "conv") -> LiteMatchConfig:
    """The paper's configuration of a variant: ``base`` (3.36M) or ``ir`` (9.58M); `e_corr`
    "transformer" takes `E_CORR_TRANSFORMER` (not the default: the base model trains on "conv")."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; choose one of {', '.join(VARIANTS)}")
    if e_corr not in E_CORR_FORMS:
        raise ValueError(f"unknown e_corr {e_corr!r}; choose one of {', '.join(E_CORR_FORMS)}")
    cfg = LiteMatchConfig(variant=variant, **(E_CORR_TRANSFORMER if e_corr == "transformer" else {}))
    if iters is not None:
        if variant != "ir":
            raise ValueError("iters applies only to the 'ir' variant; the base model is single-pass")
        cfg = dataclasses.replace(cfg, ir_iters=check_iters(iters))
    return cfg
