"""LiteMatch in PyTorch: one module per component of the paper's section 3.

- `cross_view_encoder` — E1, eqs. 1-4
- `highpass`, `high_frequency_encoder` — B_h and E2, eqs. 5-6
- `fusion` — gated fusion, eqs. 7-8
- `cost_volume` — correlation C0, cost refinement to C2 (eq. 9), read-outs
- `refinement` — non-iterative refinement (E_geo, E_corr, Psi, T_de), eq. 10
- `upsample` — convex upsampling U, eq. 11
- `ir_head` — the ConvGRU iterative refinement, eq. 12
- `litematch` — the assembled network
"""
from __future__ import annotations

from ..core.config import LiteMatchConfig, variant_config
from . import corr_transformer  # noqa: F401  (registers E_corr's transformer form)
from .litematch import STAGE1_MODULES, LiteMatch, check_pair


def build_model(variant: str = "base", iters: int | None = None, config: LiteMatchConfig | None = None) -> LiteMatch:
    """A randomly initialised LiteMatch of `variant` ("base" or "ir"); weights are loaded separately."""
    cfg = config if config is not None else variant_config(variant, iters)
    if config is not None and variant != cfg.variant:
        raise ValueError(f"config is for variant {cfg.variant!r}, not {variant!r}")
    return LiteMatch(cfg)


__all__ = ["LiteMatch", "LiteMatchConfig", "STAGE1_MODULES", "build_model", "check_pair"]
