"""PPO's linear learning-rate warm-up (``ppo.runs.lr_warmup``): each group's own rate scaled by min(1, s / W)."""

import numpy as np
import pytest
import torch

from pipeline.stages.ppo.ppo_config import PPORun
from pipeline.stages.ppo.steps import warmup_lr


def _opt() -> torch.optim.Optimizer:
    a, b = torch.nn.Parameter(torch.zeros(2)), torch.nn.Parameter(torch.zeros(1))
    return torch.optim.Adam([{"params": [a]}, {"params": [b], "lr": 1e-2}], lr=1e-4)


def test_warmup_scales_each_groups_own_rate_linearly_then_holds():
    opt, spec = _opt(), PPORun(steps=20, lr_warmup=4)
    seen = []
    for step in (1, 2, 4, 5, 20):
        warmup_lr(opt, spec, step)
        seen.append([g["lr"] for g in opt.param_groups])
    assert np.allclose(seen, [[2.5e-5, 2.5e-3], [5e-5, 5e-3], [1e-4, 1e-2], [1e-4, 1e-2], [1e-4, 1e-2]])


def test_no_warmup_leaves_the_rates_alone():
    opt = _opt()
    warmup_lr(opt, PPORun(steps=20), 1)
    assert [g["lr"] for g in opt.param_groups] == [1e-4, 1e-2]
    assert PPORun().lr_warmup is None


def test_a_warmup_outside_the_run_is_refused_naming_the_field():
    with pytest.raises(ValueError, match=r"ppo.runs\[ppo\].lr_warmup"):
        PPORun(steps=10, lr_warmup=0)
    with pytest.raises(ValueError, match=r"ppo.runs\[ppo\].lr_warmup"):
        PPORun(steps=10, lr_warmup=11)
