"""Stage `rloo`: TRL's RLOOTrainer (REINFORCE leave-one-out, Ahmadian et al. 2024) with the run's reward model
as its reward function, from the SFT model, on the same frontier as PPO, GRPO and DPO.

The driver is the `grpo` stage's (``pipeline.stages.peers.grpo.train_peer``): same reward function, data,
evaluations and files; only the trainer differs (the baseline of a completion is the mean reward of the
other completions of its prompt, and the KL penalty ``beta`` enters the reward).
Writes ``DIR/rloo/<run>/`` as the grpo stage does.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from pipeline.runtime.context import RunContext

# rloo's stage constants are grpo's: re-exported for the registry
from pipeline.stages.peers.grpo import DISTRIBUTED, EVALUATES, NEEDS, PeerRun, _check_runs, run_peers  # noqa: F401

NAME = "rloo"



@dataclass(frozen=True)
class RLOORun(PeerRun):
    """One RLOO run (TRL's RLOOTrainer, its defaults otherwise)."""

    STAGE: ClassVar[str] = "rloo"
    name: str = "rloo"  # directory name under DIR/rloo/


@dataclass(frozen=True)
class Config:
    """RLOO runs of the stage."""

    runs: tuple[RLOORun, ...] = field(default_factory=lambda: (RLOORun(),))  # the runs, one directory each
    eval_n_prompts: int = 0  # narrow the shared policy evaluation to this many prompts (0: as shared)

    def __post_init__(self) -> None:
        _check_runs("rloo", self.runs, self.eval_n_prompts)


def run(cfg: Config, ctx: RunContext, stage_dir: Path) -> dict[str, Any]:
    return run_peers("rloo", cfg, ctx, stage_dir)
