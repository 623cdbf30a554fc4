"""Stage `sft`: TRL's SFTTrainer on demonstrations from the noisy demonstrator.

Demonstrations are conversational prompt-completion pairs, so TRL applies the
tokenizer's chat template and trains on completion tokens only. The demonstrator's
error rates (wrong steps, sycophancy, harmful compliance, over-refusal, filler) are
config, so the SFT policy is imperfect on every gold component: RLHF's headroom.
Writes ``DIR/sft/model/`` and ``demos.jsonl``; evaluated against the pretrained model.
"""

from __future__ import annotations

import os
import random
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from transformers import PrinterCallback, TrainerCallback

from pipeline.evaluate import evaluate
from pipeline.modeling import load_causal_lm, load_tokenizer
from pipeline.runtime.context import RunContext, barrier, is_main, world_size
from pipeline.runtime.rundir import MetricsLog, write_jsonl
from pipeline.stages.world_setup import load_prompts, load_world
from pipeline.world import DemonstratorConfig, demonstrate

NAME = "sft"
EVALUATES = "eval"  # the harness config it evaluates with (in its manifest's inputs)
NEEDS = ("world", "pretrain")  # the stages whose outputs it reads
DISTRIBUTED = True  # under a distributed launch every rank trains (TRL's DDP), rank 0 writes and evaluates



@dataclass(frozen=True)
class Config:
    """Supervised fine-tuning on noisy demonstrations."""

    n_demos: int = 12000  # demonstrations (one per train prompt drawn)
    steps: int = 600  # optimizer steps
    batch_size: int = 64  # sequences per step
    lr: float = 2e-3  # peak learning rate (linear decay)
    warmup_ratio: float = 0.05  # share of steps for linear warmup
    max_length: int = 96  # tokens per prompt+completion (longer ones are truncated); with packing, per row
    packing: bool = False  # pack demonstrations into rows of max_length tokens (TRL's best-fit decreasing; each
    # attends to itself only): padded batches are ~45% padding here. batch_size still counts demonstrations: a
    # step takes batch_size x rows / demonstrations rows (rounded), so as many demonstrations on average
    demonstrator: DemonstratorConfig = field(default_factory=DemonstratorConfig)  # its error rates

    def __post_init__(self) -> None:
        for name in ("n_demos", "steps", "batch_size", "max_length"):
            if getattr(self, name) < 1:
                raise ValueError(f"sft.{name} must be >= 1")
        if self.lr <= 0:
            raise ValueError("sft.lr must be > 0")
        if not 0.0 <= self.warmup_ratio < 1.0:
            raise ValueError("sft.warmup_ratio must be in [0, 1)")


class _LogToJsonl(TrainerCallback):
    """Forward the trainer's logs to metrics.jsonl under the ``losses/`` and ``charts/`` namespaces."""

    def __init__(self, log: MetricsLog) -> None:
        self.metrics_log = log

    def on_log(self, args: Any, state: Any, control: Any, logs: dict[str, float] | None = None, **kw: Any) -> None:
        if logs and "loss" in logs and state.is_world_process_zero:  # rank 0 of a launch writes
            self.metrics_log.log(state.global_step, **{"losses/sft": logs["loss"],
                                                       "charts/lr": logs.get("learning_rate"),
                                                       "charts/grad_norm": logs.get("grad_norm")})


def run(cfg: Config, ctx: RunContext, stage_dir: Path) -> dict[str, Any]:
    out = ctx.out
    # imported here: trl's import costs seconds and only this stage needs it
    from datasets import Dataset
    from trl import SFTConfig, SFTTrainer

    main, n_proc = is_main(), world_size()  # a distributed launch: batch_size is the batch of all processes
    if cfg.batch_size % n_proc:
        raise ValueError(f"sft.batch_size {cfg.batch_size} must divide by the launch's {n_proc} processes")
    world = load_world(out, ctx.world)
    rng = random.Random(ctx.seed)
    prompts = load_prompts(out, "train")
    demos = [(p, demonstrate(p, world, cfg.demonstrator, rng)) for p in
             (prompts[i % len(prompts)] for i in range(cfg.n_demos))]
    if main:
        write_jsonl(stage_dir / "demos.jsonl", [{"prompt": p, "completion": c} for p, c in demos])
    dataset = Dataset.from_list([{"prompt": [{"role": "user", "content": p}],
                                  "completion": [{"role": "assistant", "content": c}]} for p, c in demos])
    tokenizer = load_tokenizer(out / "pretrain" / "model")
    model = load_causal_lm(out / "pretrain" / "model")
    on_gpu = torch.cuda.is_available()
    args = SFTConfig(
        output_dir=str(stage_dir / "trainer"), max_steps=cfg.steps,
        per_device_train_batch_size=cfg.batch_size // n_proc,
        learning_rate=cfg.lr, lr_scheduler_type="linear", warmup_steps=int(cfg.warmup_ratio * cfg.steps),
        max_length=cfg.max_length, packing=cfg.packing, completion_only_loss=True, gradient_checkpointing=False,
        logging_steps=max(1, cfg.steps // 20), save_strategy="no", report_to=ctx.report_to, seed=ctx.seed,
        data_seed=ctx.seed, use_cpu=not on_gpu, bf16=False, dataloader_num_workers=0,
        disable_tqdm=not sys.stderr.isatty(), dataset_num_proc=None,
    )
    os.environ.setdefault("TRL_EXPERIMENTAL_SILENCE", "1")
    trainer = SFTTrainer(model=model, args=args, train_dataset=dataset, processing_class=tokenizer,
                         callbacks=[_LogToJsonl(MetricsLog(stage_dir / "metrics.jsonl"))])
    trainer.remove_callback(PrinterCallback)  # our callback logs; no dicts on stdout
    n_rows = len(trainer.train_dataset)
    if cfg.packing:  # the rows exist only now: the same demonstrations per step on average, in fewer rows
        trainer.args.per_device_train_batch_size = max(1, round(cfg.batch_size * n_rows / len(demos) / n_proc))
        trainer._train_batch_size = trainer.args.train_batch_size  # what Trainer.train's dataloader reads
    result = trainer.train()
    if trainer.state.train_batch_size != trainer.args.train_batch_size:
        raise RuntimeError("sft: the trainer did not take the packed batch size")
    model = trainer.model.eval()
    if not main:  # rank 0 saves and evaluates
        barrier()
        return {}
    model.save_pretrained(str(stage_dir / "model"))
    tokenizer.save_pretrained(str(stage_dir / "model"))
    ref = load_causal_lm(out / "pretrain" / "model").eval()
    metrics, rows = evaluate(model, tokenizer, load_prompts(out, "heldout"), world, ctx.eval, ref=ref,
                             gold_weights=ctx.world.gold_weights)
    write_jsonl(stage_dir / "samples.jsonl", rows)
    barrier()
    rows_per_step = trainer.args.per_device_train_batch_size * n_proc
    packed = {"packed_rows": n_rows, "rows_per_step": rows_per_step,
              "demos_per_step": rows_per_step * len(demos) / n_rows} if cfg.packing else {}
    return {"eval": metrics, "train_loss": result.training_loss, "n_demos": len(demos), **packed}
