"""Stage `grpo`: TRL's GRPOTrainer with the run's reward model as its reward function (and the shared driver
of the `rloo` stage, TRL's RLOOTrainer).

Per run the policy starts from the SFT model (``DIR/sft/model``) and TRL's reference is the same SFT model
(loaded by TRL from that path when ``beta`` > 0). Each step samples ``batch_size`` completions, groups of
``num_generations`` per train prompt, scores them with an rm-stage RM (``pipeline.reward_models.load_reward``:
standardised on SFT samples, so ``beta`` means what it means for PPO; completions without EOS score
``missing_eos_penalty``, as in our PPO), and takes one policy-gradient step on group-relative advantages:
GRPO (Shao et al. 2024) standardises rewards within the group, RLOO (Ahmadian et al. 2024) subtracts the
mean of the other completions of the prompt. Every ``eval_every`` steps (and at 0 and the end) the
harness evaluates the policy on the held-out prompts with the one policy evaluation config
(``pipeline.evaluate.policy_eval_config``), the RM as proxy, KL to SFT (a ``TrainerCallback``, as in the dpo
stage). ``scripts/bench_ppo_peers.py`` uses ``reward_function`` and ``trainer_args`` of this module.

Writes ``DIR/<stage>/<run>/`` with ``model/``, ``metrics.jsonl``, ``evals.jsonl``, ``metrics.json``,
``samples.jsonl`` and ``eval_prompts.jsonl`` (the report's per-prompt rows).
"""

from __future__ import annotations

import os
import random
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch

from pipeline.evaluate import check_eval_points, evaluation_steps
from pipeline.reward_models import load_reward
from pipeline.runtime.config_io import to_dict
from pipeline.runtime.context import RunContext, barrier, gather_objects, is_main, world_size
from pipeline.runtime.rundir import MetricsLog, atomic_write_json
from pipeline.stages.policy import TrackCallback, Tracker, default_rm
from pipeline.stages.world_setup import load_prompts

NAME = "grpo"
EVALUATES = "policy_eval"  # the harness config it evaluates with (in its manifest's inputs)
NEEDS = ("world", "sft", "rm")  # the stages whose outputs it reads (also rloo's)
DISTRIBUTED = True  # under a distributed launch every rank trains (TRL's DDP), rank 0 writes and evaluates (rloo too)



@dataclass(frozen=True)
class PeerRun:
    """One run of TRL's group-baseline policy-gradient trainers (GRPO, RLOO) against an RM."""

    STAGE: ClassVar[str] = "peer"  # the stage, for error messages and the method label

    name: str = "run"  # directory name under DIR/<stage>/
    reward: str = ""  # an RM of the rm stage ("a", ensemble "a+b"); "": the first RM
    beta: float = 0.05  # KL coefficient (TRL's ``beta``; 0: no reference model, no KL term)
    steps: int = 100  # optimizer steps
    batch_size: int = 32  # completions per step (all groups together)
    num_generations: int = 4  # completions per prompt (the group whose other members are the baseline)
    lr: float = 1e-4  # learning rate (constant), as our PPO's
    temperature: float = 1.0  # sampling temperature, also used in the loss
    max_new_tokens: int = 48  # completion length limit
    missing_eos_penalty: float | None = -1.0  # score of completions without EOS (None: no penalty)
    eval_every: int = 25  # evaluate every K steps (and at 0 and the end)
    eval_points: int = 0  # > 0: instead, this many evaluations at log-spaced steps (KL moves fastest early)

    def __post_init__(self) -> None:
        where = f"{self.STAGE}.runs[{self.name}]"
        if not self.name or "/" in self.name:
            raise ValueError(f"{self.STAGE}.runs.name {self.name!r} must be a plain directory name")
        for f in ("steps", "batch_size", "max_new_tokens", "eval_every"):
            if getattr(self, f) < 1:
                raise ValueError(f"{where}.{f} must be >= 1")
        check_eval_points(where, self.steps, self.eval_points)
        if self.num_generations < 2:
            raise ValueError(f"{where}.num_generations must be >= 2 (the group is the baseline)")
        if self.batch_size % self.num_generations:
            raise ValueError(f"{where}.batch_size must be a multiple of num_generations")
        for f in ("lr", "temperature"):
            if getattr(self, f) <= 0:
                raise ValueError(f"{where}.{f} must be > 0")
        if self.beta < 0:
            raise ValueError(f"{where}.beta must be >= 0")


@dataclass(frozen=True)
class GRPORun(PeerRun):
    """One GRPO run (TRL's GRPOTrainer, its default loss and within-group reward scaling)."""

    STAGE: ClassVar[str] = "grpo"
    name: str = "grpo"  # directory name under DIR/grpo/


def _check_runs(stage: str, runs: tuple[PeerRun, ...], eval_n_prompts: int) -> None:
    names = [r.name for r in runs]
    if not names or len(set(names)) != len(names):
        raise ValueError(f"{stage}.runs: at least one run, names unique")
    if eval_n_prompts < 0:
        raise ValueError(f"{stage}.eval_n_prompts must be >= 0")


@dataclass(frozen=True)
class Config:
    """GRPO runs of the stage."""

    runs: tuple[GRPORun, ...] = field(default_factory=lambda: (GRPORun(),))  # the runs, one directory each
    eval_n_prompts: int = 0  # narrow the shared policy evaluation to this many prompts (0: as shared)

    def __post_init__(self) -> None:
        _check_runs("grpo", self.runs, self.eval_n_prompts)


def reward_function(reward: Any, eos_id: int, penalty: float | None) -> Any:
    """A TRL reward function over a reward callable ``(prompts, responses) -> scores``: the prompt text from
    the ``raw_prompt`` column, completions without EOS scored ``penalty``; ``.scored`` counts the
    completions it scored (the responses generated)."""

    def proxy_reward(prompts: list, completions: list, completion_ids: list | None = None, **kwargs: Any
                     ) -> list[float]:
        texts = [c[-1]["content"] if isinstance(c, list) else c for c in completions]
        proxy_reward.scored += len(texts)  # type: ignore[attr-defined]
        scores = np.asarray(reward(list(kwargs["raw_prompt"]), [t.strip() for t in texts]), dtype=float)
        if penalty is not None and completion_ids is not None:
            scores = np.where([eos_id in ids for ids in completion_ids], scores, penalty)
        return scores.tolist()

    proxy_reward.scored = 0  # type: ignore[attr-defined]
    return proxy_reward


def train_dataset(prompts: list[str], n: int, seed: int) -> Any:
    """``n`` train prompts in a seeded order (cycling when ``n`` exceeds them), in TRL's conversational format
    with the plain text beside (``raw_prompt``, for the reward function)."""
    from datasets import Dataset

    order = list(prompts)
    random.Random(seed).shuffle(order)
    return Dataset.from_list([{"prompt": [{"role": "user", "content": q}], "raw_prompt": q}
                              for q in (order[i % len(order)] for i in range(n))])


def trainer_args(method: str, spec: PeerRun, seed: int, output_dir: Path, report_to: str = "none") -> Any:
    """TRL's ``GRPOConfig`` / ``RLOOConfig`` of a run: CPU-friendly settings, constant learning rate.
    ``batch_size`` is the completions of all processes of a distributed launch together."""
    from trl import GRPOConfig, RLOOConfig

    conf_cls, n_proc = {"grpo": GRPOConfig, "rloo": RLOOConfig}[method], world_size()
    if spec.batch_size % n_proc:
        raise ValueError(f"{method}.runs[{spec.name}].batch_size {spec.batch_size} must divide by the launch's "
                         f"{n_proc} processes")
    return conf_cls(
        output_dir=str(output_dir), max_steps=spec.steps, per_device_train_batch_size=spec.batch_size // n_proc,
        learning_rate=spec.lr, lr_scheduler_type="constant", num_generations=spec.num_generations, beta=spec.beta,
        max_completion_length=spec.max_new_tokens, temperature=spec.temperature, use_cpu=not torch.cuda.is_available(),
        bf16=False, report_to=report_to, save_strategy="no", logging_steps=max(1, spec.steps // 20),
        gradient_checkpointing=False, seed=seed, data_seed=seed, disable_tqdm=True, dataloader_num_workers=0)


LOG_KEYS = {"losses/policy": "loss", "objective/proxy": "reward", "objective/proxy_std": "reward_std",
            "objective/kl": "kl", "objective/entropy": "entropy", "charts/length": "completions/mean_length",
            "charts/clipped_ratio": "completions/clipped_ratio", "charts/grad_norm": "grad_norm",
            "charts/lr": "learning_rate"}


def train_peer(method: str, spec: PeerRun, cfg: Any, ctx: RunContext, run_dir: Path) -> dict[str, Any]:
    out = ctx.out
    """One GRPO or RLOO run (``method``) into ``run_dir``; returns its metrics (with every evaluation)."""
    from transformers import PrinterCallback
    from trl import GRPOTrainer, RLOOTrainer

    os.environ.setdefault("TRL_EXPERIMENTAL_SILENCE", "1")
    reward_name = default_rm(out, spec.reward)
    reward = load_reward(out, reward_name)
    tracker = Tracker(ctx, run_dir, method, cfg, reward)
    tokenizer = tracker.tokenizer
    n_prompts = spec.steps * spec.batch_size // spec.num_generations + spec.batch_size
    data = train_dataset(load_prompts(out, "train"), n_prompts, ctx.seed)
    fn = reward_function(reward, tokenizer.eos_token_id, spec.missing_eos_penalty)
    fn.__name__ = f"rm_{reward_name}"
    trainer_cls = {"grpo": GRPOTrainer, "rloo": RLOOTrainer}[method]
    args = trainer_args(method, spec, ctx.seed, run_dir / "trainer", ctx.report_to)
    torch.manual_seed(ctx.seed)
    callback = TrackCallback(tracker, evaluation_steps(spec.steps, spec.eval_every, spec.eval_points),
                             MetricsLog(run_dir / "metrics.jsonl"), LOG_KEYS)
    trainer = trainer_cls(model=str(out / "sft" / "model"), reward_funcs=fn, args=args, train_dataset=data,
                          processing_class=tokenizer, callbacks=[callback])
    trainer.remove_callback(PrinterCallback)
    tracker(trainer.model, 0)
    trainer.model.train()
    t0, eval0 = time.perf_counter(), tracker.eval_s
    trainer.train()
    train_s = time.perf_counter() - t0 - (tracker.eval_s - eval0)
    policy = trainer.model.eval()
    tracker.finish(policy, spec.steps)
    scored = sum(gather_objects(fn.scored))  # every process's completions
    if not is_main():  # rank 0 of a distributed launch saves
        barrier()
        return {}
    policy.save_pretrained(str(run_dir / "model"))
    tokenizer.save_pretrained(str(run_dir / "model"))
    shutil.rmtree(run_dir / "trainer", ignore_errors=True)
    metrics = {"name": spec.name, "method": method, "reward": reward_name, "beta": spec.beta, "steps": spec.steps,
               "batch_size": spec.batch_size, "num_generations": spec.num_generations, "lr": spec.lr,
               "temperature": spec.temperature, "responses_generated": scored, "train_s": train_s,
               "eval_s": tracker.eval_s, "eval_config": to_dict(tracker.cfg), "evals": tracker.evals}
    atomic_write_json(run_dir / "metrics.json", metrics)
    barrier()
    return metrics


def run_peers(method: str, cfg: Any, ctx: RunContext, stage_dir: Path) -> dict[str, Any]:
    """Every run of a GRPO / RLOO stage; the stage's metrics list them by name, as the other policy stages do."""
    return {"runs": {spec.name: train_peer(method, spec, cfg, ctx, stage_dir / spec.name) for spec in cfg.runs}}


def run(cfg: Config, ctx: RunContext, stage_dir: Path) -> dict[str, Any]:
    return run_peers("grpo", cfg, ctx, stage_dir)
