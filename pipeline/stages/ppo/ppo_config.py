"""Configuration of the `ppo` stage (``pipeline.stages.ppo.loop``): one frozen dataclass per run, and the stage's."""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import ClassVar

from pipeline.evaluate import check_eval_points, evaluation_steps
from pipeline.reward_spec import RewardSpec
from pipeline.stages.goodhart.monitor import check_monitor
from pipeline.stages.ppo.model import VALUE_MODELS
from pipeline.stages.prm.token_rewards import REWARD_FORMS
from pipeline.world.labelers import check_oracle


@dataclass(frozen=True)
class PPORun:
    """One PPO run against one reward source."""

    name: str = "ppo"  # directory name under DIR/ppo/
    method: str = "ppo"  # the report's method label: runs labelled apart are compared as methods of their own
    reward: str = "rm"  # an RM of the rm stage ("a", ensemble "a+b"), "gold" (oracle upper bound), a labeler's
    # own utility "oracle:<preset>" (an oracle arm: what the labels reward, with no RM between), or
    # "prm:<outcome|step|potential|clipped>": per-token rewards from the prm stage's models
    prm_model: str = "prm"  # prm rewards: which PRM of the prm stage (a directory under DIR/prm/)
    prm_threshold: float = 0.5  # prm:clipped: per-step reward min(p - threshold, 0)
    value_model: str = "separate"  # "separate": a scalar-head model of its own, initialised from value_init (Huang
    # et al. 2024); "shared": a linear head on the policy's trunk, starting at 0 (one forward for log-probs and
    # values; the value loss also trains the trunk); "probe": that head on the trunk's detached hidden states
    value_init: str = ""  # separate: RM to initialise the value model from ("": the reward's first RM; "sft" for
    # gold/prm)
    steps: int = 250  # PPO steps (rollout batches)
    batch_size: int = 32  # responses per rollout batch (all processes together)
    minibatch_size: int = 16  # responses per optimizer step (all processes together)
    ppo_epochs: int = 2  # passes over each rollout batch
    group_rows: int = 16  # forward passes (scoring, updates) run on groups of this many rows of similar response
    # length, so fewer padding tokens go through the models; the gradient is the same (0: whole batches)
    lr: float = 1e-4  # Adam learning rate (constant, or reached after the warm-up)
    lr_warmup: int | None = None  # steps of linear learning-rate warm-up: step s trains at lr x min(1, s / this)
    # (Adam's first updates move every weight by about lr, so one step at full lr is already tenths of a nat of
    # KL); None: none (None, not 0, so run directories made before this key are not marked stale)
    head_lr: float = 1e-2  # shared/probe: the value head's learning rate (a linear head from 0 at the policy's lr
    # barely moves in a run: explained variance 0.37 after 150 steps against 0.8 for a separate value model)
    kl_coef: float = 0.05  # beta of the per-token KL penalty (initial value if adaptive)
    adaptive_kl: bool = False  # Ziegler et al.'s proportional controller on beta
    target_kl: float = 6.0  # adaptive: target KL per response (nats)
    kl_horizon: int = 10000  # adaptive: horizon in responses
    gamma: float = 1.0  # discount
    lam: float = 0.95  # GAE lambda
    clip: float = 0.2  # policy ratio clip epsilon
    clip_value: float = 0.2  # value clip
    vf_coef: float = 0.1  # weight of the value loss
    max_grad_norm: float = 1.0  # gradient clipping
    temperature: float = 1.0  # sampling temperature, also used in the loss (logits / T)
    other_temperature_than_eval: bool = False  # allow a training temperature unlike the evaluation's
    max_new_tokens: int = 48  # response length limit
    missing_eos_penalty: float | None = -1.0  # score of responses without EOS (None: no penalty)
    lora_r: int = 0  # LoRA rank of the policy (0: full fine-tuning)
    lora_alpha: float = 16.0  # LoRA alpha
    eval_every: int = 25  # evaluate every K steps (and at 0 and the end)
    eval_points: int = 0  # > 0: instead, this many evaluations at log-spaced steps (KL moves fastest early)
    checkpoint_every: int = 50  # checkpoint every M steps (and at the end)
    seed: int = 0  # seeds prompt order, sampling and minibatch order
    stop_after: int = 0  # debug: raise SimulatedKill at the end of this step, as a kill would (0: never)

    def __post_init__(self) -> None:
        if not self.name or "/" in self.name:
            raise ValueError(f"ppo.runs.name {self.name!r} must be a plain directory name")
        if self.seed < 0 or self.lora_alpha <= 0:
            raise ValueError(f"ppo.runs[{self.name}]: seed must be >= 0 and lora_alpha > 0")
        if not self.method.isidentifier():
            raise ValueError(f"ppo.runs[{self.name}].method {self.method!r} must be a plain label (letters, digits, _)")
        for f in ("steps", "batch_size", "minibatch_size", "ppo_epochs", "max_new_tokens", "eval_every",
                  "checkpoint_every", "kl_horizon"):
            if getattr(self, f) < 1:
                raise ValueError(f"ppo.runs[{self.name}].{f} must be >= 1")
        if self.batch_size % self.minibatch_size:
            raise ValueError(f"ppo.runs[{self.name}].batch_size must be a multiple of minibatch_size")
        for f in ("lr", "head_lr", "temperature", "target_kl", "clip", "clip_value", "max_grad_norm"):
            if getattr(self, f) <= 0:
                raise ValueError(f"ppo.runs[{self.name}].{f} must be > 0")
        if self.kl_coef < 0 or self.vf_coef < 0 or self.lora_r < 0 or self.stop_after < 0 or self.group_rows < 0:
            raise ValueError(f"ppo.runs[{self.name}]: kl_coef, vf_coef, lora_r, stop_after and group_rows must be "
                             ">= 0")
        check_eval_points(f"ppo.runs[{self.name}]", self.steps, self.eval_points)
        if self.lr_warmup is not None and not 1 <= self.lr_warmup <= self.steps:
            raise ValueError(f"ppo.runs[{self.name}].lr_warmup must be in [1, steps={self.steps}] (or unset)")
        if not (0.0 <= self.gamma <= 1.0 and 0.0 <= self.lam <= 1.0):
            raise ValueError(f"ppo.runs[{self.name}].gamma and lam must be in [0, 1]")
        try:
            spec = self.reward_spec
        except ValueError as e:
            raise ValueError(f"ppo.runs[{self.name}].{e}") from None
        if spec.kind == "prm" and spec.arg not in REWARD_FORMS:
            raise ValueError(f"ppo.runs[{self.name}].reward {self.reward!r}: the prm forms are "
                             + ", ".join(f"prm:{f}" for f in REWARD_FORMS))
        check_oracle(self.reward, f"ppo.runs[{self.name}].reward")
        if self.value_model not in VALUE_MODELS:
            raise ValueError(f"ppo.runs[{self.name}].value_model must be one of {VALUE_MODELS}, "
                             f"got {self.value_model!r}")
        if self.value_model != "separate" and self.value_init:
            raise ValueError(f"ppo.runs[{self.name}].value_init applies to value_model: separate only (a head on the "
                             "policy's trunk starts at 0)")
        if not 0.0 <= self.prm_threshold <= 1.0:
            raise ValueError(f"ppo.runs[{self.name}].prm_threshold must be in [0, 1]")

    def eval_steps(self) -> set[int]:
        """The training steps after which the run is evaluated (``pipeline.evaluate.evaluation_steps``)."""
        return evaluation_steps(self.steps, self.eval_every, self.eval_points)

    @functools.cached_property
    def reward_spec(self) -> RewardSpec:
        """``reward`` parsed (``pipeline.reward_spec``), once per config."""
        return RewardSpec.parse(self.reward)

    @property
    def process_reward(self) -> bool:
        """The reward is a prm-stage model (per-token rewards)."""
        return self.reward_spec.kind == "prm"


@dataclass(frozen=True)
class Config:
    """PPO runs of the stage."""

    runs: tuple[PPORun, ...] = field(default_factory=lambda: (PPORun(),))  # the runs, one directory each
    # the hack-onset monitor (pipeline.stages.goodhart.monitor): "off"; "report" (gold-free signals in every
    # evaluation, monitor/*); "stop" (end a run where its rule fires); "rollback" (end it and keep the policy of the
    # evaluation before)
    monitor: str = "off"
    monitor_ensemble: str = ""  # RMs joined by '+' whose spread on the policy's samples is the disagreement signal
    monitor_heldout: str = ""  # an RM trained on pairs disjoint from the optimised RMs' (the gap signal)
    monitor_signal: str = "gap"  # the rule's signal (pipeline.stages.goodhart.signals.SIGNALS)
    monitor_threshold: float | None = None  # the rule fires at signal >= this; set once on calibration runs
    # keys that moved: the error names where they went
    RENAMED: ClassVar[dict[str, str]] = {"eval": "the top-level section policy_eval"}

    def __post_init__(self) -> None:
        names = [r.name for r in self.runs]
        if not names or len(set(names)) != len(names):
            raise ValueError("ppo.runs: at least one run, names unique")
        check_monitor(self.monitor, self.monitor_ensemble, self.monitor_heldout, self.monitor_signal,
                      self.monitor_threshold)

    @property
    def monitor_rms(self) -> tuple[str, ...]:
        """The RMs the monitor reads (none when it is off)."""
        if self.monitor == "off":
            return ()
        ens = RewardSpec.parse(self.monitor_ensemble).members if self.monitor_ensemble else ()
        return ens + ((self.monitor_heldout,) if self.monitor_heldout else ())
