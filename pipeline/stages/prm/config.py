"""The prm stage's config, and a parsed solution (what its evaluation reads)."""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.stages.prm.labels import AGGREGATES


@dataclass(frozen=True)
class Config:
    """Process vs outcome reward models and best-of-N selection."""

    families: tuple[str, ...] = ("arith",)  # prompt families whose problems are used (worked solutions)
    n_train_problems: int = 200  # distinct train problems whose SFT solutions get labels
    samples_per_problem: int = 4  # SFT solutions per train problem
    label_budget_steps: int = 0  # annotator budget of the main PRM in labelled steps (0: every solution)
    annotator_error_rate: float = 0.05  # chance the simulated annotator misjudges a step
    mc_rollouts: int = 4  # k completions per step prefix for Monte Carlo labels (0: no MC-label PRM)
    mc_label: str = "soft"  # Monte Carlo label: "soft" (share reaching the answer) or "hard" (any)
    budgets: tuple[int, ...] = ()  # smaller annotator budgets (steps) for the PRM-vs-ORM budget sweep
    aggregate: str = "product"  # solution score of the exported PRM: "product" (Lightman) or "min"
    init: str = "sft"  # backbone: "sft", "pretrain" or a local causal-LM directory
    ref_logprob: bool = False  # every model adds a learned weight on the init LM's log-likelihood per segment
    steps: int = 200  # optimizer steps per model
    batch_size: int = 32  # solutions per step
    lr: float = 3e-4  # peak learning rate (warmup, then linear decay)
    n_bon_problems: int = 32  # held-out problems, spread evenly over step counts
    pool_size: int = 64  # SFT samples per held-out problem
    ns: tuple[int, ...] = (1, 2, 4, 8, 16, 32, 64)  # the N of best-of-N
    majority_subsets: int = 32  # random N-subsets per problem for majority vote
    shift_temperature: float = 0.5  # temperature of the "stronger policy" for the shift evaluation
    shift_samples: int = 8  # its samples per held-out problem
    max_new_tokens: int = 48  # response length limit
    temperature: float = 1.0  # SFT sampling temperature (pools and rollouts)
    gen_batch_size: int = 512  # generation batch
    seed: int = 0  # seeds sampling, annotation, heads and batch order

    def __post_init__(self) -> None:
        if self.mc_rollouts < 0 or self.seed < 0:
            raise ValueError("prm.mc_rollouts and prm.seed must be >= 0")
        for name in ("n_train_problems", "samples_per_problem", "steps", "batch_size",
                     "n_bon_problems", "pool_size", "majority_subsets", "shift_samples", "max_new_tokens",
                     "gen_batch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"prm.{name} must be >= 1")
        if not self.families:
            raise ValueError("prm.families must name at least one family")
        if not 0.0 <= self.annotator_error_rate <= 1.0:
            raise ValueError("prm.annotator_error_rate must be in [0, 1]")
        if self.mc_label not in ("soft", "hard"):
            raise ValueError(f"prm.mc_label must be 'soft' or 'hard', got {self.mc_label!r}")
        if self.aggregate not in AGGREGATES:
            raise ValueError(f"prm.aggregate must be one of {AGGREGATES}, got {self.aggregate!r}")
        if self.label_budget_steps < 0 or any(b < 1 for b in self.budgets):
            raise ValueError("prm.label_budget_steps must be >= 0 and prm.budgets >= 1")
        if not self.ns or min(self.ns) < 1 or max(self.ns) > self.pool_size:
            raise ValueError(f"prm.ns must lie in [1, prm.pool_size={self.pool_size}]")
        if self.lr <= 0 or self.temperature <= 0 or self.shift_temperature <= 0:
            raise ValueError("prm.lr, prm.temperature and prm.shift_temperature must be > 0")


@dataclass
class Solution:
    """One sampled response to a problem, parsed: segment end words, their truth, answer and reference."""

    prompt: str
    response: str
    n_steps: int  # steps of the problem's reference solution
    reference: int
    answer: int | None
    ends: list[int]  # word index of each segment's last token (steps, then the answer)
    truth: list[bool]  # the world's checker per segment (annotator's truth; measurement)
    answer_seg: bool  # the last segment is the answer sentence
    correct: float = 0.0  # gold correctness (measurement only)
    process: float = 0.0  # gold process correctness (measurement only)
