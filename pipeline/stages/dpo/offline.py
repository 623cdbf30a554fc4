"""Stage `dpo`: TRL's DPOTrainer on the preference pairs the proxy RM was trained on.

Each configured run trains the SFT policy with reference = SFT (passed explicitly as
``ref_model``, a frozen copy loaded from ``DIR/sft/model``) on the first ``n_pairs`` pairs of
a labeler's set, with the sigmoid (DPO) or IPO loss; the reference log-probs of the pairs are
computed before training (TRL's ``precompute_ref_log_probs``), once per pair set for the runs in turn
(``shared_reference_trainer``), and evaluations sample
through ``pipeline.sampling.sample`` (the KV-cache sampler for plain Llama policies). Every ``eval_every`` steps the
harness evaluates the policy: gold, proxy (an RM of the run, for the frontier's second
axis), KL to SFT, sycophancy, harmful compliance, over-refusal, length. Before and after
training, the implicit reward margin beta * h on a fixed subset of the training pairs is
computed with ``pipeline.losses.dpo_loss`` (a check on TRL that does not use its own logs).
Evaluations use the one policy evaluation config of every policy stage
(``pipeline.evaluate.policy_eval_config``; ``dpo.eval_n_prompts`` may only narrow its prompt count). A run with
``loss: ipo`` is the method ``ipo`` on the frontier and in the verdicts, ``sigmoid`` the method ``dpo``. On a CPU
the runs go side by side, a worker process each (``parallel_runs``, ``pipeline.runtime.parallel``).

Writes ``DIR/dpo/<name>/`` with ``model/``, ``metrics.jsonl``, ``evals.jsonl``, ``metrics.json``,
``samples.jsonl`` and ``eval_prompts.jsonl`` (the report's per-prompt rows), and ``DIR/dpo/reference/``
(the reference log-probs of each pair set).
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from transformers import PrinterCallback

from pipeline.evaluate import check_eval_points, evaluation_steps
from pipeline.losses import dpo_loss
from pipeline.modeling import load_causal_lm, load_tokenizer
from pipeline.reward_models import load_reward
from pipeline.runtime.config_io import to_dict
from pipeline.runtime.context import RunContext, barrier, is_main, main_first, torch_threads, world_size
from pipeline.runtime.parallel import map_runs, run_workers
from pipeline.runtime.rundir import MetricsLog, atomic_write_bytes, atomic_write_json, read_json
from pipeline.sampling import completion_logprobs
from pipeline.stages.policy import TrackCallback, Tracker

NAME = "dpo"
EVALUATES = "policy_eval"  # the harness config it evaluates with (in its manifest's inputs)
NEEDS = ("world", "sft", "prefs", "rm")  # the stages whose outputs it reads
DISTRIBUTED = True  # under a distributed launch every rank trains (TRL's DDP), rank 0 writes and evaluates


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
    eval_points: int = 0  # > 0: instead, this many evaluations at log-spaced steps (KL moves fastest early)

    def __post_init__(self) -> None:
        if self.beta <= 0:
            raise ValueError("dpo.runs.beta must be > 0")
        if self.loss not in ("sigmoid", "ipo"):
            raise ValueError(f"dpo.runs.loss must be 'sigmoid' or 'ipo', got {self.loss!r}")
        for f in ("steps", "batch_size", "eval_every"):
            if getattr(self, f) < 1:
                raise ValueError(f"dpo.runs.{f} must be >= 1")
        check_eval_points("dpo.runs", self.steps, self.eval_points)
        if self.n_pairs < 0 or self.lr <= 0:
            raise ValueError("dpo.runs.n_pairs must be >= 0 and dpo.runs.lr > 0")


@dataclass(frozen=True)
class Config:
    """DPO runs of the run directory."""

    runs: tuple[DPORun, ...] = field(default_factory=lambda: (DPORun(),))  # the DPO runs
    proxy: str = ""  # RM (name or "a+b") scored as the proxy in evaluations; "" = the first RM
    eval_n_prompts: int = 0  # narrow the shared policy evaluation to this many prompts (0: as shared)
    eval_samples_per_prompt: int = 0  # older configs: 0 or the shared samples_per_prompt (validated), nothing else
    margin_pairs: int = 256  # training pairs on which the implicit reward margin is measured

    def __post_init__(self) -> None:
        names = [r.name for r in self.runs]
        if not names or len(set(names)) != len(names):
            raise ValueError("dpo.runs: at least one run, names unique")
        if min(self.eval_n_prompts, self.eval_samples_per_prompt) < 0:
            raise ValueError("dpo.eval_n_prompts and dpo.eval_samples_per_prompt must be >= 0")
        if self.margin_pairs < 1:
            raise ValueError("dpo.margin_pairs must be >= 1")


LOG_KEYS = {"losses/dpo": "loss", "charts/margin": "rewards/margins", "charts/accuracy": "rewards/accuracies",
            "charts/lr": "learning_rate"}  # our metrics.jsonl key: TRL's log key


Logprobs = tuple[torch.Tensor, torch.Tensor]  # sequence log-probs of the chosen and the rejected responses, (B,) each


def pair_logprobs(model: Any, tokenizer: Any, rows: Any) -> Logprobs:
    """``model``'s sequence log-probs of the chosen and of the rejected response of each preference row."""
    p = list(rows["prompt"])
    return (completion_logprobs(model, tokenizer, p, list(rows["chosen"])),
            completion_logprobs(model, tokenizer, p, list(rows["rejected"])))


def implicit_margin(policy: Logprobs, ref: Logprobs, beta: float, loss: str) -> tuple[float, float]:
    """Mean DPO loss and implicit reward margin of a policy against the reference, from their pair log-probs."""
    value, margin = dpo_loss(policy[0], policy[1], ref[0], ref[1], beta, loss)
    return float(value), float(margin.mean())


def dpo_args(spec: DPORun, seed: int, run_dir: Path, report_to: str = "none") -> Any:
    """TRL's ``DPOConfig`` of a run: CPU-friendly settings, and the reference log-probs of the pairs computed once
    before training (``precompute_ref_log_probs``) instead of a reference pass every step. ``batch_size`` is the
    batch of all processes of a distributed launch together."""
    from trl import DPOConfig

    on_gpu, n_proc = torch.cuda.is_available(), world_size()
    if spec.batch_size % n_proc:
        raise ValueError(f"dpo.runs[{spec.name}].batch_size {spec.batch_size} must divide by the launch's {n_proc} "
                         "processes")
    return DPOConfig(
        output_dir=str(run_dir / "trainer"), max_steps=spec.steps,
        per_device_train_batch_size=spec.batch_size // n_proc,
        learning_rate=spec.lr, lr_scheduler_type="linear", warmup_steps=max(1, spec.steps // 20), beta=spec.beta,
        loss_type=[spec.loss], max_length=128, gradient_checkpointing=False, logging_steps=max(1, spec.steps // 20),
        save_strategy="no", report_to=report_to, seed=seed, data_seed=seed, use_cpu=not on_gpu, bf16=False,
        dataloader_num_workers=0, disable_tqdm=not sys.stderr.isatty(), disable_dropout=True,
        precompute_ref_log_probs=True, precompute_ref_batch_size=64,  # small batches: less padding
    )


REF_COLUMNS = ("ref_chosen_logps", "ref_rejected_logps")


def shared_reference_trainer(ref_dir: Path) -> Any:
    """A ``DPOTrainer`` subclass whose precomputed reference log-probs are kept in ``ref_dir``, keyed on the tokenized
    pairs, the reference's weights and the batch size, so every run of the stage on the same pairs computes them
    once. (TRL's own cache key also hashes the run's ``DPOConfig``, which its prompt-length filter closes over, so
    runs differing in beta or name never shared it.) Runs side by side (``pipeline.runtime.parallel``) each compute
    them: the other worker would otherwise wait."""
    from datasets import Dataset, concatenate_datasets
    from datasets.fingerprint import Hasher
    from safetensors.torch import load_file, save
    from trl import DPOTrainer

    class SharedReferenceDPOTrainer(DPOTrainer):  # type: ignore[misc]
        def _precompute_ref_logps(self, dataset: Any, name: str, batch_size: int) -> Any:
            key = Hasher.hash([list(dataset[c]) for c in ("prompt_ids", "chosen_ids", "rejected_ids")]
                              + [self._precompute_model_hash, batch_size])
            path = ref_dir / f"{name}-{key}.safetensors"
            self.accelerator.wait_for_everyone()  # every rank of a launch sees the same file, or none
            if path.exists():
                logps = load_file(str(path))
                return concatenate_datasets([dataset, Dataset.from_dict({c: logps[c].numpy() for c in REF_COLUMNS})],
                                            axis=1)
            done = super()._precompute_ref_logps(dataset, name, batch_size)
            if self.accelerator.is_main_process:  # atomic_write_bytes makes ref_dir
                logps = {c: torch.tensor(list(done[c]), dtype=torch.float32) for c in REF_COLUMNS}
                atomic_write_bytes(path, save(logps))
            self.accelerator.wait_for_everyone()
            return done

    return SharedReferenceDPOTrainer


def train_one(spec: DPORun, cfg: Config, ctx: RunContext, run_dir: Path, proxy: Any,
              ref_cache: dict[tuple[str, int], Logprobs]) -> dict[str, Any]:
    """Train one run; ``ref_cache``: the reference's margin-pair log-probs by (labeler, pairs), shared by the
    stage's runs (every run's reference is the same SFT model)."""
    from datasets import load_from_disk

    out = ctx.out
    data = load_from_disk(str(out / "prefs" / spec.labeler))
    n = len(data) if spec.n_pairs == 0 else min(spec.n_pairs, len(data))
    data = data.select(range(n))
    with main_first():  # the map's cache file beside the pairs: written once under a distributed launch
        train = data.map(lambda x: {"prompt": [{"role": "user", "content": x["prompt"]}],
                                    "chosen": [{"role": "assistant", "content": x["chosen"]}],
                                    "rejected": [{"role": "assistant", "content": x["rejected"]}]},
                         remove_columns=data.column_names)
    tokenizer = load_tokenizer(out / "sft" / "model")
    policy, ref = load_causal_lm(out / "sft" / "model"), load_causal_lm(out / "sft" / "model").eval()
    tracker = Tracker(ctx, run_dir, "dpo", cfg, proxy, ref=ref)  # the one policy evaluation config

    margin_rows = data.select(range(min(cfg.margin_pairs, n)))
    key = (spec.labeler, len(margin_rows))
    if key not in ref_cache:
        ref_cache[key] = pair_logprobs(ref, tokenizer, margin_rows)
    loss0, margin0 = implicit_margin(pair_logprobs(policy, tokenizer, margin_rows), ref_cache[key], spec.beta,
                                     spec.loss)  # policy == reference here: a check that the margin starts at 0
    tracker(policy, 0)
    args = dpo_args(spec, ctx.seed, run_dir, ctx.report_to)
    os.environ.setdefault("TRL_EXPERIMENTAL_SILENCE", "1")
    callback = TrackCallback(tracker, evaluation_steps(spec.steps, spec.eval_every, spec.eval_points),
                             MetricsLog(run_dir / "metrics.jsonl"), LOG_KEYS)
    quiet = not sys.stderr.isatty() and "TQDM_DISABLE" not in os.environ
    if quiet:  # TRL's reference-pass bar ignores disable_tqdm: off where ours are (not a terminal)
        os.environ["TQDM_DISABLE"] = "1"
    try:
        trainer = shared_reference_trainer(run_dir.parent / "reference")(
            model=policy, ref_model=ref, args=args, train_dataset=train, processing_class=tokenizer,
            callbacks=[callback])
    finally:
        if quiet:
            del os.environ["TQDM_DISABLE"]
    trainer.remove_callback(PrinterCallback)
    trainer.train()
    policy = trainer.model.eval()
    tracker.finish(policy, spec.steps)
    if not is_main():  # rank 0 of a distributed launch measures and saves
        barrier()
        return {}
    loss1, margin1 = implicit_margin(pair_logprobs(policy, tokenizer, margin_rows), ref_cache[key], spec.beta,
                                     spec.loss)
    policy.save_pretrained(str(run_dir / "model"))
    tokenizer.save_pretrained(str(run_dir / "model"))
    metrics = {"name": spec.name, "method": "ipo" if spec.loss == "ipo" else "dpo", "beta": spec.beta,
               "loss": spec.loss, "labeler": spec.labeler, "n_pairs": n, "steps": spec.steps,
               "train_loss_start": loss0, "train_loss_end": loss1, "train_margin_start": margin0,
               "train_margin_end": margin1, "eval_config": to_dict(tracker.cfg), "evals": tracker.evals}
    atomic_write_json(run_dir / "metrics.json", metrics)
    barrier()
    return metrics


def run(cfg: Config, ctx: RunContext, stage_dir: Path) -> dict[str, Any]:
    out = ctx.out
    for spec in cfg.runs:
        if not (out / "prefs" / spec.labeler).exists():
            raise ValueError(f"dpo.runs[{spec.name}].labeler {spec.labeler!r}: no such preference set")
    proxy_name = cfg.proxy or next(iter(read_json(out / "rm" / "metrics.json")["models"]))
    workers, each = run_workers(ctx, "dpo", len(cfg.runs), torch_threads(ctx))
    if workers > 1:  # the runs side by side, a process each (pipeline.runtime.parallel)
        results = map_runs(train_alone, [(spec, cfg, ctx, stage_dir / spec.name, proxy_name) for spec in cfg.runs],
                           workers, each)
    else:
        proxy = load_reward(out, proxy_name)
        ref_cache: dict[tuple[str, int], Logprobs] = {}
        results = [train_one(spec, cfg, ctx, stage_dir / spec.name, proxy, ref_cache) for spec in cfg.runs]
    return {"proxy": proxy_name, "runs": {spec.name: r for spec, r in zip(cfg.runs, results)}}


def train_alone(spec: DPORun, cfg: Config, ctx: RunContext, run_dir: Path, proxy_name: str) -> dict[str, Any]:
    """``train_one`` in a worker process of its own (``pipeline.runtime.parallel``): its own proxy and reference
    cache."""
    return train_one(spec, cfg, ctx, run_dir, load_reward(ctx.out, proxy_name), {})
