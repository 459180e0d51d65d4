"""`litematch train --schedule`: Selective-IGEV's OneCycle (the paper's) beside ours."""
from __future__ import annotations

import pytest
import torch

from litematch_sdk.data.provenance import train_command
from litematch_sdk.training.schedules import lr_multiplier, paper_one_cycle
from litematch_sdk.training.train import TrainConfig, one_cycle


def test_paper_schedule_is_selective_igevs_one_cycle() -> None:
    """torch's OneCycleLR as Selective-IGEV's train_stereo.py builds it, stepped over a 10k-step run."""
    steps, peak = 10_000, 2e-4
    opt = torch.optim.AdamW([torch.nn.Parameter(torch.zeros(1))], lr=peak)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, peak, steps, pct_start=0.01, cycle_momentum=False,
                                                anneal_strategy="linear")
    theirs = []
    for _ in range(steps):
        theirs.append(opt.param_groups[0]["lr"] / peak)
        opt.step()
        sched.step()
    ours = [paper_one_cycle(s / steps) for s in range(steps)]
    assert max(abs(a - b) for a, b in zip(ours, theirs)) < 0.011      # 1 step in 100 of the warm-up
    assert paper_one_cycle(0.0) == pytest.approx(1 / 25) and paper_one_cycle(0.01) == pytest.approx(1.0)
    assert paper_one_cycle(1.0) == pytest.approx(1 / 250_000) and paper_one_cycle(0.5) == pytest.approx(0.505, 1e-3)


def test_the_schedule_is_chosen_by_name_and_recorded() -> None:
    assert lr_multiplier("ours", 0.025, one_cycle) == one_cycle(0.025)
    assert lr_multiplier("paper", 0.005, one_cycle) == paper_one_cycle(0.005) != one_cycle(0.005)
    with pytest.raises(ValueError, match="schedule must be one of ours, paper, got 'cosine'"):
        lr_multiplier("cosine", 0.5, one_cycle)
    assert "--schedule paper" in train_command(vars(TrainConfig(schedule="paper")))
    assert "--schedule" not in train_command(vars(TrainConfig()))      # ours: earlier records keep their command
