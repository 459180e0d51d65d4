"""The paper's parameter budget per component, read off its own tables, and ours beside it.

Table 4 adds one component per row, so the differences between its rows are the components'
sizes; Table S1 gives the IR total. Each component names the top-level modules that hold it.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch.nn as nn


@dataclass(frozen=True)
class Component:
    name: str
    modules: tuple[str, ...]      # parameter-name prefixes
    paper_params: float           # millions
    source: str                   # how the paper's figure is derived


COMPONENTS = (
    Component("HFE", ("e2", "fusions"), 0.15, 'Table 4: "+HFE" - "+CVC-Loss" = 2.42 - 2.27'),
    Component("CA", ("e1.blocks",), 0.32, 'Table 4: "+HFE+CA" - "+HFE" = 2.74 - 2.42'),
    Component("E_corr", ("refine.corr",), 0.11, 'Table 4: "Base" - "+HFE+Refin. (w/o Corr)" = 3.36 - 3.25'),
    Component("cost-volume refinement", ("cost_refine",), 0.62, "Table 4: 3.25 - 2.74 + 0.11"),
    Component("baseline (E1 stem + NIR)", ("e1.stem", "refine"), 2.27, 'Table 4: "Baseline" row'),
    Component("IR head", ("ir",), 6.22, "Table S1: 9.58 - 3.36"),
)

#: Table S1 totals, millions.
PAPER_TOTALS = {"base": 3.36, "ir": 9.58}
#: Bands the model is held to (tests/test_model.py): each component, and the totals.
COMPONENT_TOLERANCE = 0.15
TOTAL_TOLERANCE = 0.02

#: Table 3's "GFLOPs" at 384x1248, which count MACs at ONE refinement iteration: its RAFT-Stereo row
#: (525.9) is RAFT-Stereo's evaluation configuration at one iteration (526.0 GMACs; 2,915 at 32).
PAPER_GMACS = {"base": 79.8, "ir": 179.0}
GMACS_SIZE = (384, 1248)
#: The IR model is held to PAPER_GMACS["ir"] at one iteration, base to PAPER_GMACS["base"], +-10 %.
GMACS_TOLERANCE = 0.10
#: Each iteration beyond the first (the update without the convex mask), GMACs at GMACS_SIZE:
#: RAFT-Stereo's multi-level update at hidden 128 costs 67 of its 77 G per call outside the mask.
IR_ITER_GMACS_BAND = (60.0, 95.0)


def count_params(model: nn.Module, prefixes: tuple[str, ...]) -> int:
    return sum(p.numel() for n, p in model.named_parameters()
               if any(n == pre or n.startswith(pre + ".") for pre in prefixes))


def component_table(model: nn.Module) -> list[dict]:
    """One row per component present in `model`: ours, the paper's, and the ratio."""
    rows = []
    for c in COMPONENTS:
        ours = count_params(model, c.modules)
        if ours:
            rows.append({"component": c.name, "modules": list(c.modules), "params": ours,
                         "paper_params": int(c.paper_params * 1e6), "ratio": round(ours / (c.paper_params * 1e6), 3),
                         "source": c.source})
    return rows
