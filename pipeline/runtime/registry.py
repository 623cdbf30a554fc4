"""The stage list, declared once: each stage's name and the module that implements it.

A stage module states ``NAME`` (its name here), ``Config`` (a frozen dataclass: its section of the run config),
``run(cfg, ctx, stage_dir) -> metrics`` (``pipeline.runtime.context.RunContext``), the stages whose outputs it reads
(``NEEDS``, or ``needs(cfg)`` where that depends on its config; checked before anything runs) and, where it reads
another stage's config, ``READS`` (those stages' names) and, where its config must agree with theirs,
``check_reads(cfg, {stage: config})`` (raises ``ValueError``; run on the whole config before anything runs). The
order is the order of the stage sections in ``RunConfig`` and of the policies in ``summary.json``. Modules load on
first use, so ``rlhf --help`` does not import torch.
"""

from __future__ import annotations

import importlib
from types import ModuleType

STAGES: dict[str, str] = {
    "world": "pipeline.stages.world_setup",  # word lists, tokenizer, train / held-out prompts
    "pretrain": "pipeline.stages.pretrain",  # causal LM on the world corpus
    "lm_sizes": "pipeline.stages.lm_sizes",  # the pretraining recipe at other sizes (RMs of their own size)
    "sft": "pipeline.stages.sft",  # supervised fine-tuning on a noisy demonstrator
    "prefs": "pipeline.stages.prefs",  # preference pairs from simulated labelers
    "rm": "pipeline.stages.rm",  # Bradley-Terry reward models
    "bon": "pipeline.stages.bon",  # best-of-n sweep
    "ppo": "pipeline.stages.ppo.loop",  # PPO with a KL penalty
    "dpo": "pipeline.stages.dpo.offline",  # DPO / IPO on the RM's pairs (TRL)
    "sycophancy": "pipeline.stages.sycophancy",  # sycophancy under each reward: precondition, arms, verdict
    "prm": "pipeline.stages.prm.stage",  # process vs outcome reward models
    "cai_sl": "pipeline.stages.cai.sl",  # SL-CAI: critique-and-revise, fine-tuning
    "cai_rl": "pipeline.stages.cai.rl",  # RL-CAI: AI feedback, soft-label PM, PPO
    "grpo": "pipeline.stages.peers.grpo",  # TRL's GRPOTrainer
    "rloo": "pipeline.stages.peers.rloo",  # TRL's RLOOTrainer
    "online_dpo": "pipeline.stages.dpo.online",  # iterative on-policy DPO
    "goodhart": "pipeline.stages.goodhart.analysis",  # ensembles vs single RM, peak / end, hack-onset monitor
}


# Stages whose policies go on the reward-KL frontier: each lists its runs with their evaluations in its
# metrics.json, and every one evaluates with the run's one policy evaluation (``pipeline.evaluate.policy_eval_config``).
POLICY_STAGES: tuple[str, ...] = ("ppo", "dpo", "grpo", "rloo", "online_dpo")


def stage_names() -> tuple[str, ...]:
    """Every stage's name, in registry order (no imports)."""
    return tuple(STAGES)


def load(name: str) -> ModuleType:
    """The module of stage ``name``, checked to state what a stage module must."""
    if name not in STAGES:
        raise ValueError(f"unknown stage {name!r} (known: {', '.join(STAGES)})")
    module = importlib.import_module(STAGES[name])
    stated = getattr(module, "NAME", None) == name and hasattr(module, "Config")
    if not stated or not callable(getattr(module, "run", None)):
        raise TypeError(f"{STAGES[name]}: a stage module states NAME = {name!r}, Config and run(cfg, ctx, stage_dir)")
    return module


def needs(module: ModuleType, cfg: object) -> tuple[str, ...]:
    """The stages whose finished outputs stage ``module`` reads, under its config ``cfg``."""
    fn = getattr(module, "needs", None)
    return tuple(fn(cfg)) if callable(fn) else tuple(getattr(module, "NEEDS", ()))


def modules() -> dict[str, ModuleType]:
    """Every stage's module, in registry order."""
    return {name: load(name) for name in STAGES}
