"""Learning-rate schedules of `litematch train --schedule` as multipliers of the peak LR over training
progress in [0, 1] (steps, or elapsed time under --minutes).

"ours" is `train.one_cycle` (5 % linear warm-up from 2 %, linear decay to a 2 % floor), chosen for
the short CPU runs of the shipped starters; "paper" is the OneCycle of Selective-IGEV's trainer, which
the paper trains with (docs/training.md): ``OneCycleLR(pct_start=0.01, anneal_strategy='linear',
cycle_momentum=False)`` at torch's default div_factor 25 and final_div_factor 1e4.
"""
from __future__ import annotations

from collections.abc import Callable

SCHEDULES = ("ours", "paper")
#: Selective-IGEV's OneCycle: warm-up share, start (peak / div_factor) and end (start / final_div_factor).
PAPER_PCT_START = 0.01
PAPER_START = 1 / 25
PAPER_END = PAPER_START / 1e4


def paper_one_cycle(progress: float) -> float:
    """Selective-IGEV's OneCycle multiplier: linear from 1/25 to 1 over the first 1 %, then linear to 1/250000.

    (Their trainer sizes the cycle at num_steps + 100, so its last LR sits 100 steps short of this end:
    a difference below 1e-3 of the peak over 200k steps.)"""
    p = min(max(progress, 0.0), 1.0)
    if p < PAPER_PCT_START:
        return PAPER_START + (1 - PAPER_START) * p / PAPER_PCT_START
    return 1 - (1 - PAPER_END) * (p - PAPER_PCT_START) / (1 - PAPER_PCT_START)


def lr_multiplier(schedule: str, progress: float, ours: Callable[[float], float]) -> float:
    """The multiplier of `schedule` at `progress`; `ours` is the trainer's own OneCycle (`train.one_cycle`)."""
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule must be one of {', '.join(SCHEDULES)}, got {schedule!r}")
    return paper_one_cycle(progress) if schedule == "paper" else ours(progress)
