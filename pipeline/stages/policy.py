"""What every policy stage on the reward-KL frontier shares: held-out tracking evaluations and their files.

A ``Tracker`` evaluates a policy of a run with the harness (``pipeline.evaluate.evaluate``) under the one
policy evaluation config (``policy_eval_config``: the run context's ``policy_eval``, narrowed by the stage),
against the SFT reference, with a proxy RM and the SFT samples as win-rate baseline, and keeps what the report
reads: the evaluations (``evals.jsonl``, and the ``evals`` list of the run's ``metrics.json``) and one row per
(evaluation step, prompt) (``pipeline.runtime.rundata.EVAL_PROMPTS_FILE``, via
``pipeline.runtime.rundata.per_prompt_rows``). ``TrackCallback`` runs it every K steps inside a Hugging Face
``Trainer`` and logs the trainer's losses under namespaced keys.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from transformers import TrainerCallback

from pipeline.evaluate import evaluate, load_baseline, policy_eval_config
from pipeline.external_prefs import proxy_baseline, proxy_win_rate
from pipeline.modeling import load_causal_lm, load_tokenizer
from pipeline.runtime.context import RunContext, barrier, is_main
from pipeline.runtime.rundata import (
    CHECKPOINT_SAMPLES_FILE,
    EVAL_PROMPTS_FILE,
    checkpoint_sample_rows,
    gold_unknown,
    per_prompt_rows,
)
from pipeline.runtime.rundir import MetricsLog, read_json, write_jsonl
from pipeline.stages.world_setup import load_prompts, load_world


def default_rm(out: Path, name: str = "") -> str:
    """``name``, or (empty) the first RM the rm stage trained."""
    return name or next(iter(read_json(out / "rm" / "metrics.json")["models"]))


class Tracker:
    """Held-out evaluations of one run of policy stage ``stage``; ``tracker(model, step)`` evaluates and records.
    Under a distributed launch rank 0 evaluates and writes while the other ranks wait (``{}`` there)."""

    def __init__(self, ctx: RunContext, run_dir: Path, stage: str, stage_cfg: Any, proxy: Any, ref: Any = None,
                 out: Path | None = None, extra: Callable[[list[dict[str, Any]]], dict[str, Any]] | None = None
                 ) -> None:
        out = ctx.out if out is None else out  # a view of the run directory (cai_rl's arms) reads its own prompts
        self.ctx, self.run_dir, self.extra = ctx, run_dir, extra  # extra: more metrics from the evaluation's rows
        self.world = load_world(out, ctx.world)
        self.tokenizer = load_tokenizer(out / "sft" / "model")
        self.ref = ref if ref is not None else load_causal_lm(out / "sft" / "model").eval()
        self.heldout = load_prompts(out, "heldout")
        self.cfg = policy_eval_config(ctx.policy_eval, stage, stage_cfg)
        sft_samples = out / "sft" / "samples.jsonl"  # SFT eval samples: win rates judged by gold
        self.baseline = load_baseline(sft_samples) if sft_samples.exists() else None
        self.proxy = proxy
        # no gold (a preference dataset from disk): the win rate against SFT is judged by the proxy instead
        self.proxy_baseline = proxy_baseline(out, proxy) if gold_unknown(out) else None
        self.evals: list[dict[str, Any]] = []
        self.prompt_rows: list[dict[str, Any]] = []  # per (evaluation step, prompt): what the verdicts need
        self.last_rows: list[dict[str, Any]] = []
        self.ckpt_rows: list[dict[str, Any]] = []  # the first samples of every evaluation (the HTML report)
        self.eval_s = 0.0
        self.last_step: int | None = None  # the step of the last evaluation (on every rank of a launch)
        run_dir.mkdir(parents=True, exist_ok=True)
        self.log = MetricsLog(run_dir / "evals.jsonl")

    RESUMABLE = ("evals", "last_rows", "prompt_rows", "ckpt_rows", "eval_s")  # what a checkpoint keeps of it

    def state(self) -> dict[str, Any]:
        """What a resumed run needs of the tracker (``RESUMABLE``)."""
        return {k: getattr(self, k) for k in self.RESUMABLE}

    def resume(self, state: dict[str, Any]) -> None:
        """Continue from ``state`` (``state()`` of the killed run)."""
        for k in self.RESUMABLE:
            setattr(self, k, state.get(k, getattr(self, k)))
        self.last_step = self.evals[-1]["step"] if self.evals else None

    def __call__(self, model: Any, step: int, **fields: Any) -> dict[str, Any]:
        """Evaluate ``model`` at ``step``; the row is ``{step, **fields, **metrics}``."""
        t = time.perf_counter()
        self.last_step = step
        if not is_main():
            barrier()
            self.eval_s += time.perf_counter() - t
            return {}
        m, self.last_rows = evaluate(model, self.tokenizer, self.heldout, self.world, self.cfg, ref=self.ref,
                                     gold_weights=self.ctx.world.gold_weights, proxy=self.proxy,
                                     baseline=self.baseline)
        if self.extra is not None:
            m |= self.extra(self.last_rows)
        if self.proxy_baseline is not None:
            m |= proxy_win_rate(self.last_rows, self.proxy_baseline)
        row = {"step": step, **fields, **m}
        self.evals.append(row)
        self.prompt_rows += per_prompt_rows(step, self.last_rows)
        self.ckpt_rows += checkpoint_sample_rows(step, self.last_rows)
        self.log.log(**row)
        barrier()
        self.eval_s += time.perf_counter() - t
        return row

    def finish(self, model: Any, steps: int) -> None:
        """Evaluate at ``steps`` unless the last evaluation was there; write the per-prompt rows and the last
        evaluation's samples (``samples.jsonl``)."""
        if self.last_step != steps:  # on rank 0: no evaluation yet, or the last one elsewhere
            self(model, steps)
        if not is_main():
            return
        write_jsonl(self.run_dir / EVAL_PROMPTS_FILE, self.prompt_rows)
        write_jsonl(self.run_dir / "samples.jsonl", self.last_rows)
        write_jsonl(self.run_dir / CHECKPOINT_SAMPLES_FILE, self.ckpt_rows)


class TrackCallback(TrainerCallback):
    """Inside a ``Trainer``: the tracker after each step of ``steps`` (the model back in train mode after), and
    the trainer's logs into ``metrics.jsonl`` as ``{our key: logs[trainer key]}`` for the keys of ``keys``."""

    def __init__(self, tracker: Tracker, steps: set[int], log: MetricsLog, keys: dict[str, str]) -> None:
        self.tracker, self.steps, self.metrics_log, self.keys = tracker, steps, log, keys

    def on_log(self, args: Any, state: Any, control: Any, logs: dict[str, float] | None = None, **kw: Any) -> None:
        if logs and "loss" in logs and state.is_world_process_zero:  # rank 0 of a launch writes
            self.metrics_log.log(state.global_step, **{ours: logs.get(theirs) for ours, theirs in self.keys.items()})

    def on_step_end(self, args: Any, state: Any, control: Any, model: Any = None, **kw: Any) -> None:
        if state.global_step in self.steps:
            self.tracker(model, state.global_step)
            model.train()
