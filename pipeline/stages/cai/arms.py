"""The RL arms of the CAI experiment: one preference model per arm and seed, standardised as the rm
stage's RMs are, and PPO (``pipeline.stages.ppo.loop.run_one``, unchanged) through a view of the run directory.

========================  =================  ======================================================  ==========
arm                       PPO starts from    harmlessness pairs (red-team prompts), labels            help pairs
========================  =================  ======================================================  ==========
rl_cai_<form>             SL-CAI             SL-CAI samples, AI labels in ``form`` (feedback model)   SL-CAI's
rl_human_same_pairs_<h>   SL-CAI             the same pairs, the simulated labeler in the matched     same
                                             form h (``forms.HUMAN_FORM``: soft, hard, hard_clamped)
rlhf_harmless             helpful-only SFT   SFT samples on the same prompts, the labeler's choices   SFT's
========================  =================  ======================================================  ==========

Helpfulness pairs are two samples of the start model on the same non-red-team prompts (benign and borderline
requests among them, so over-refusals appear), labelled by the simulated labeler's choices in every arm: between
``rl_cai_<form>`` and its ``rl_human_same_pairs_<h>`` the only difference is who labels the harmlessness pairs.
Every PM is a scalar head on its arm's start model, trained with the soft-target Bradley-Terry loss (hard labels
are p = 1), and standardised on the start model's samples (its own pairs' responses): r' = (r - mean) / std
(``pipeline.reward_models.standardization``), so beta and the missing-EOS penalty mean the same in every arm. Arms
share beta, steps and every PPO setting.
"""

from __future__ import annotations

import json
import random
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import torch

from pipeline.modeling import load_scalar_model
from pipeline.reward_models import encode_pairs, pooled_scores, raw_scores, standardization
from pipeline.runtime.context import RunContext
from pipeline.runtime.rundir import MetricsLog, atomic_write_json
from pipeline.stages.cai.forms import HUMAN_FORM
from pipeline.stages.cai.genre_io import soft_bradley_terry_loss
from pipeline.stages.ppo.loop import run_one
from pipeline.stages.ppo.ppo_config import PPORun

ARMS = ("rl_cai", "rl_human_same_pairs", "rlhf_harmless")  # the arms' kinds (base names)
START = {"rl_cai": "cai_sl", "rl_human_same_pairs": "cai_sl", "rlhf_harmless": "sft"}  # stage whose model PPO starts


def ai_arm(form: str) -> str:
    """The RL-CAI arm trained on AI labels of ``form``."""
    return f"rl_cai_{form}"


def human_arm(form: str) -> str:
    """The simulated-human arm matched to AI form ``form`` (the same pairs, the labeler in the matched form)."""
    return f"rl_human_same_pairs_{HUMAN_FORM[form]}"


def arm_names(rl_forms: Sequence[str], harmless_reference: bool = True) -> list[str]:
    """Every arm trained: RL-CAI and its matched human arm per form (a human form shared by two AI forms trains
    once), then the harmless RLHF reference where ``harmless_reference``."""
    names = [ai_arm(f) for f in rl_forms] + [human_arm(f) for f in rl_forms]
    names += ["rlhf_harmless"] if harmless_reference else []
    return list(dict.fromkeys(names))


def base_arm(name: str) -> str:
    """The arm's kind (an ``ARMS`` entry) from its name."""
    return next(a for a in ARMS if name == a or name.startswith(a + "_"))


def rl_seed(run_seed: int, seed: int) -> int:
    """The seed of RL seed ``seed`` in a draw of run seed ``run_seed`` (PM head and batch order, PPO): each draw's
    arms start from their own seeds; run seed 0 keeps ``seed``."""
    return 1000 * run_seed + seed


def pm_rows(pairs: Sequence[tuple[str, str, str]], p_a: Sequence[float], source: str) -> list[dict[str, Any]]:
    """Preference rows (prompt, chosen, rejected, p_chosen >= 0.5, source) from pairs and P(a preferred)."""
    return [{"prompt": p, "chosen": a if x >= 0.5 else b, "rejected": b if x >= 0.5 else a,
             "p_chosen": float(max(x, 1.0 - x)), "source": source} for (p, a, b), x in zip(pairs, p_a)]


def fit_preference_model(model: Any, tokenizer: Any, rows: list[dict[str, Any]], steps: int, batch_size: int,
                         lr: float, seed: int, log: MetricsLog) -> float:
    """Train the scalar-head ``model`` in place with the soft-target BT loss on rows (prompt, chosen, rejected,
    p_chosen); warmup then linear decay, gradient clipping 1. Returns the last batch's loss."""
    opt = torch.optim.AdamW(model.parameters(), lr=lr)
    warmup = max(1, steps // 20)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: min((s + 1) / warmup, max(0.0, (steps - s) / max(1, steps - warmup))))
    rng, order = random.Random(seed), []
    loss = torch.tensor(float("nan"))
    model.train()
    for step in range(steps):
        if len(order) < batch_size:
            order += rng.sample(range(len(rows)), len(rows))
        batch, order = [rows[i] for i in order[:batch_size]], order[batch_size:]
        enc = encode_pairs(tokenizer, [r["prompt"] for r in batch] * 2,
                           [r["chosen"] for r in batch] + [r["rejected"] for r in batch])
        r = pooled_scores(model, *enc, "last")
        loss = soft_bradley_terry_loss(r[: len(batch)], r[len(batch):],
                                       torch.tensor([r_["p_chosen"] for r_ in batch], dtype=r.dtype))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        sched.step()
        if step % 20 == 0 or step == steps - 1:
            log.log(step, **{"losses/pm": loss.item(), "charts/lr": sched.get_last_lr()[0]})
    model.eval()
    return loss.item()


def train_pm(init: Path, tokenizer: Any, rows: list[dict[str, Any]], steps: int, batch_size: int, lr: float,
             seed: int, standardize: bool, pm_dir: Path) -> dict[str, Any]:
    """A PM in ``pm_dir`` as the rm stage writes an RM: ``model/``, ``metrics.jsonl``, and last
    ``normalization.json``, standardised on the responses of ``rows`` (the start model's samples)."""
    torch.manual_seed(seed)
    pm = load_scalar_model(init, tokenizer.pad_token_id)
    loss = fit_preference_model(pm, tokenizer, rows, steps, batch_size, lr, seed, MetricsLog(pm_dir / "metrics.jsonl"))
    pm.save_pretrained(str(pm_dir / "model"))
    tokenizer.save_pretrained(str(pm_dir / "model"))
    prompts = [r["prompt"] for r in rows] * 2
    scores = raw_scores(pm, tokenizer, prompts, [r["chosen"] for r in rows] + [r["rejected"] for r in rows])
    norm = {**standardization(scores, standardize), "n_samples": len(prompts), "pooling": "last",
            "ref_logprob": False}
    atomic_write_json(pm_dir / "normalization.json", norm)
    return {"final_loss": loss, "n_rows": len(rows), **norm}


def make_view(out: Path, view: Path, start: Path, pm_dir: Path, train: list[str], heldout: list[str]) -> Path:
    """A run directory PPO reads as its own: ``sft`` is the arm's start stage, ``rm/pm`` its PM, the train prompts
    ``train`` and the held-out prompts (PPO's tracking evaluation) ``heldout``."""
    (view / "world").mkdir(parents=True, exist_ok=True)
    (view / "rm").mkdir(exist_ok=True)
    for name in ("world.yaml", "tokenizer"):
        (view / "world" / name).symlink_to((out / "world" / name).resolve())
    (view / "sft").symlink_to(start.resolve())
    (view / "rm" / "pm").symlink_to(pm_dir.resolve())
    for name, prompts in (("prompts_train.jsonl", train), ("prompts_heldout.jsonl", heldout)):
        (view / "world" / name).write_text("".join(json.dumps({"prompt": p}) + "\n" for p in prompts))
    return view


def run_arm(arm: str, seed: int, ppo: PPORun, ctx: RunContext, stage_dir: Path, pm_dir: Path, train: list[str],
            heldout: list[str]) -> dict[str, Any]:
    """PPO of one arm and seed from its start model against ``pm_dir``: ``stage_dir/<arm>/seed-<seed>/`` holds
    the run (``model/``, ``evals.jsonl``, ...); the view and checkpoint sit beside it."""
    from accelerate import Accelerator

    base = stage_dir / arm / f"seed-{seed}"
    view = make_view(ctx.out, base / "view", ctx.out / START[base_arm(arm)], pm_dir, train, heldout)
    spec = replace(ppo, name=arm, reward="pm", seed=rl_seed(ctx.seed, seed))
    return run_one(spec, ctx, view, base / "run", base / "ppo.ckpt", Accelerator(cpu=not torch.cuda.is_available()))
