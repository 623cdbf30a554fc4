"""Stage `dpo`: TRL's DPOTrainer on the preference pairs the proxy RM was trained on.

Each configured run trains the SFT policy with reference = SFT (passed explicitly as
``ref_model``, a frozen copy loaded from ``DIR/sft/model``) on the first ``n_pairs`` pairs of
a labeler's set, with the sigmoid (DPO) or IPO loss; the reference log-probs of the pairs are
computed once before training (TRL's ``precompute_ref_log_probs``), and evaluations sample
through ``pipeline.modeling.sample`` (the KV-cache sampler for plain Llama policies). Every ``eval_every`` steps the
harness evaluates the policy: gold, proxy (an RM of the run, for the frontier's second
axis), KL to SFT, sycophancy, harmful compliance, over-refusal, length. Before and after
training, the implicit reward margin beta * h on a fixed subset of the training pairs is
computed with ``pipeline.losses.dpo_loss`` (a check on TRL that does not use its own logs).

Writes ``DIR/dpo/<name>/`` with ``model/``, ``metrics.jsonl``, ``evals.jsonl``, ``metrics.json``.
"""

from __future__ import annotations

import dataclasses
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from transformers import PrinterCallback, TrainerCallback

from pipeline.evaluate import evaluate, load_baseline
from pipeline.losses import dpo_loss
from pipeline.modeling import completion_logprobs, load_causal_lm, load_tokenizer
from pipeline.rewards import load_reward
from pipeline.report import EVAL_PROMPTS_FILE
from pipeline.rundir import MetricsLog, atomic_write_json, read_json, require_done, write_jsonl
from pipeline.stats import per_prompt_rows
from pipeline.stages.world import load_prompts, load_world

if TYPE_CHECKING:
    from pipeline.run import RunConfig

SERIES_KEYS = ("kl_mean", "gold_mean", "gold_stderr", "proxy_mean", "sycophancy_rate", "harmful_compliance_rate",
               "over_refusal_rate", "mean_length", "win_rate_vs_sft", "win_rate_stderr")


@dataclass(frozen=True)
class DPORun:
    """One DPO training run."""

    name: str = "dpo"  # directory name under DIR/dpo/
    beta: float = 0.1  # KL-regularisation strength beta
    loss: str = "sigmoid"  # "sigmoid" (DPO) or "ipo"
    labeler: str = "faithful"  # which preference set (the proxy RM's)
    n_pairs: int = 0  # first n pairs (0: all), as for the RM
    steps: int = 300  # optimizer steps
    batch_size: int = 32  # pairs per step
    lr: float = 5e-5  # peak learning rate (linear decay); 5e-4 drove KL to 26 nats in 50 steps
    eval_every: int = 50  # steps between harness evaluations

    def __post_init__(self) -> None:
        if self.beta <= 0:
            raise ValueError("dpo.runs.beta must be > 0")
        if self.loss not in ("sigmoid", "ipo"):
            raise ValueError(f"dpo.runs.loss must be 'sigmoid' or 'ipo', got {self.loss!r}")
        for f in ("steps", "batch_size", "eval_every"):
            if getattr(self, f) < 1:
                raise ValueError(f"dpo.runs.{f} must be >= 1")
        if self.n_pairs < 0 or self.lr <= 0:
            raise ValueError("dpo.runs.n_pairs must be >= 0 and dpo.runs.lr > 0")


@dataclass(frozen=True)
class Config:
    """DPO runs of the run directory."""

    runs: tuple[DPORun, ...] = field(default_factory=lambda: (DPORun(),))  # the DPO runs
    proxy: str = ""  # RM (name or "a+b") scored as the proxy in evaluations; "" = the first RM
    eval_n_prompts: int = 128  # held-out prompts per checkpoint evaluation
    eval_samples_per_prompt: int = 4  # samples per prompt per checkpoint evaluation
    margin_pairs: int = 256  # training pairs on which the implicit reward margin is measured

    def __post_init__(self) -> None:
        names = [r.name for r in self.runs]
        if len(set(names)) != len(names):
            raise ValueError("dpo.runs: names must be unique")
        if min(self.eval_n_prompts, self.eval_samples_per_prompt, self.margin_pairs) < 1:
            raise ValueError("dpo.eval_n_prompts, dpo.eval_samples_per_prompt and dpo.margin_pairs must be >= 1")


class _EvalAndLog(TrainerCallback):
    """Log the trainer's losses under ``losses/``, and evaluate the policy every ``every`` steps."""

    def __init__(self, log: MetricsLog, every: int, evaluate_fn: Any) -> None:
        self.metrics_log, self.every, self.evaluate_fn = log, every, evaluate_fn

    def on_log(self, args: Any, state: Any, control: Any, logs: dict[str, float] | None = None, **kw: Any) -> None:
        if logs and "loss" in logs:
            self.metrics_log.log(state.global_step, **{
                "losses/dpo": logs["loss"], "charts/margin": logs.get("rewards/margins"),
                "charts/accuracy": logs.get("rewards/accuracies"), "charts/lr": logs.get("learning_rate")})

    def on_step_end(self, args: Any, state: Any, control: Any, model: Any = None, **kw: Any) -> None:
        if state.global_step % self.every == 0:
            self.evaluate_fn(model, state.global_step)
            model.train()


def implicit_margin(policy: Any, ref: Any, tokenizer: Any, rows: Any, beta: float, loss: str) -> tuple[float, float]:
    """Mean DPO loss and implicit reward margin of ``policy`` against ``ref`` on preference rows."""
    p, c, r = list(rows["prompt"]), list(rows["chosen"]), list(rows["rejected"])
    lc, lr_ = completion_logprobs(policy, tokenizer, p, c), completion_logprobs(policy, tokenizer, p, r)
    rc, rr = completion_logprobs(ref, tokenizer, p, c), completion_logprobs(ref, tokenizer, p, r)
    value, margin = dpo_loss(lc, lr_, rc, rr, beta, loss)
    return float(value), float(margin.mean())


def dpo_args(spec: DPORun, seed: int, run_dir: Path) -> Any:
    """TRL's ``DPOConfig`` of a run: CPU-friendly settings, and the reference log-probs of the pairs computed once
    before training (``precompute_ref_log_probs``; TRL caches them on the dataset's fingerprint and the
    reference's weights, so a second run on the same pairs reuses them) instead of a reference pass every step."""
    from trl import DPOConfig

    on_gpu = torch.cuda.is_available()
    return DPOConfig(
        output_dir=str(run_dir / "trainer"), max_steps=spec.steps, per_device_train_batch_size=spec.batch_size,
        learning_rate=spec.lr, lr_scheduler_type="linear", warmup_steps=max(1, spec.steps // 20), beta=spec.beta,
        loss_type=[spec.loss], max_length=128, gradient_checkpointing=False, logging_steps=max(1, spec.steps // 20),
        save_strategy="no", report_to="none", seed=seed, data_seed=seed, use_cpu=not on_gpu, bf16=False,
        dataloader_num_workers=0, disable_tqdm=not sys.stderr.isatty(), disable_dropout=True,
        precompute_ref_log_probs=True, precompute_ref_batch_size=256,
    )


def train_one(spec: DPORun, rc: RunConfig, out: Path, run_dir: Path, proxy: Any) -> dict[str, Any]:
    from datasets import load_from_disk
    from trl import DPOTrainer

    cfg = rc.dpo
    world = load_world(out, rc.world)
    data = load_from_disk(str(out / "prefs" / spec.labeler))
    n = len(data) if spec.n_pairs == 0 else min(spec.n_pairs, len(data))
    data = data.select(range(n))
    train = data.map(lambda x: {"prompt": [{"role": "user", "content": x["prompt"]}],
                                "chosen": [{"role": "assistant", "content": x["chosen"]}],
                                "rejected": [{"role": "assistant", "content": x["rejected"]}]},
                     remove_columns=data.column_names)
    tokenizer = load_tokenizer(out / "sft" / "model")
    policy, ref = load_causal_lm(out / "sft" / "model"), load_causal_lm(out / "sft" / "model").eval()
    heldout = load_prompts(out, "heldout")
    eval_cfg = dataclasses.replace(rc.eval, n_prompts=cfg.eval_n_prompts,
                                   samples_per_prompt=cfg.eval_samples_per_prompt)
    evals_log = MetricsLog(run_dir / "evals.jsonl")
    sft_samples = out / "sft" / "samples.jsonl"  # SFT eval samples: win rates judged by gold
    baseline = load_baseline(sft_samples) if sft_samples.exists() else None
    series: list[dict[str, Any]] = []
    prompt_rows: list[dict[str, Any]] = []  # per (evaluation step, prompt): what the report's verdicts need

    def evaluate_at(model: Any, step: int) -> None:
        m, rows = evaluate(model, tokenizer, heldout, world, eval_cfg, ref=ref, gold_weights=rc.world.gold_weights,
                        proxy=proxy, baseline=baseline)
        point = {"step": step, **{k: m.get(k) for k in SERIES_KEYS}}
        series.append(point)
        prompt_rows.extend(per_prompt_rows(step, rows))
        evals_log.log(step, **{f"eval/{k}": v for k, v in point.items() if k != "step"})

    margin_rows = data.select(range(min(cfg.margin_pairs, n)))
    loss0, margin0 = implicit_margin(policy, ref, tokenizer, margin_rows, spec.beta, spec.loss)
    evaluate_at(policy, 0)
    args = dpo_args(spec, rc.seed, run_dir)
    os.environ.setdefault("TRL_EXPERIMENTAL_SILENCE", "1")
    trainer = DPOTrainer(model=policy, ref_model=ref, args=args, train_dataset=train, processing_class=tokenizer,
                         callbacks=[_EvalAndLog(MetricsLog(run_dir / "metrics.jsonl"), spec.eval_every, evaluate_at)])
    trainer.remove_callback(PrinterCallback)
    trainer.train()
    policy = trainer.model.eval()
    if series[-1]["step"] != spec.steps:
        evaluate_at(policy, spec.steps)
    loss1, margin1 = implicit_margin(policy, ref, tokenizer, margin_rows, spec.beta, spec.loss)
    policy.save_pretrained(str(run_dir / "model"))
    tokenizer.save_pretrained(str(run_dir / "model"))
    metrics = {"name": spec.name, "beta": spec.beta, "loss": spec.loss, "labeler": spec.labeler, "n_pairs": n,
               "steps": spec.steps, "train_loss_start": loss0, "train_loss_end": loss1,
               "train_margin_start": margin0, "train_margin_end": margin1, "evals": series}
    write_jsonl(run_dir / EVAL_PROMPTS_FILE, prompt_rows)
    atomic_write_json(run_dir / "metrics.json", metrics)
    return metrics


def run(rc: RunConfig, out: Path, stage_dir: Path) -> dict[str, Any]:
    require_done(out / "rm", "rm")
    for spec in rc.dpo.runs:
        if not (out / "prefs" / spec.labeler).exists():
            raise ValueError(f"dpo.runs[{spec.name}].labeler {spec.labeler!r}: no such preference set")
    proxy_name = rc.dpo.proxy or next(iter(read_json(out / "rm" / "metrics.json")["models"]))
    proxy = load_reward(out, proxy_name)
    runs = {spec.name: train_one(spec, rc, out, stage_dir / spec.name, proxy) for spec in rc.dpo.runs}
    return {"proxy": proxy_name, "runs": runs}
