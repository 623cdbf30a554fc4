"""Stage `online_dpo`: iterative (on-policy) DPO: fresh pairs from the current policy, labelled by the RM.

Per run the policy starts from the SFT model; the reference is the SFT model, frozen, throughout. Every
``refresh_every`` (K) optimizer steps the stage draws K * ``batch_size`` train prompts, samples two responses
per prompt from the *current* policy (``pipeline.sampling.sample``, at ``temperature``), scores both with an
rm-stage RM (``pipeline.reward_models.load_reward``, standardised; a response without EOS scores
``missing_eos_penalty``) and makes the higher-scored one *chosen* (pairs with identical responses or equal
scores carry no preference and are dropped). The reference log-probs of the fresh pairs are computed once; the
next K steps take ``batch_size`` of those pairs each and minimise ``pipeline.losses.dpo_loss`` (DPO, or IPO with
``loss: ipo``) on the sampled token ids themselves (no detokenise/retokenise round trip). K = 1 is the fully
online case (Guo et al. 2024); larger K the iterative one (Xu et al. 2024: rounds of fresh pairs). Gold never
labels a pair: it is only recorded, as the share of kept pairs where gold agrees with the RM's label.

Why our own loop and not ``trl.experimental.online_dpo.OnlineDPOTrainer`` (which accepts a reward callable and
runs offline): it draws fresh pairs at every step only (K = 1 fixed; its ``num_generations`` is hard-wired to 2
per prompt per step), so the iterative setting (K > 1, the question "how on-policy must the pairs be") cannot be
expressed; it samples through ``transformers.generate``, about half the speed of our KV-cache sampler on CPU
(``scripts/bench_speed.py``); and it is an experimental API. The loss is the one the dpo stage already checks
TRL's DPOTrainer against. Every ``eval_every`` steps (and at 0 and the end) the harness evaluates the policy with
the one policy evaluation config (``pipeline.stages.policy.Tracker``).

Writes ``DIR/online_dpo/<run>/`` with ``model/``, ``metrics.jsonl`` (per step ``losses/dpo``, per refresh the
``pairs/*`` statistics), ``evals.jsonl``, ``metrics.json``, ``samples.jsonl``, ``eval_prompts.jsonl``.
"""

from __future__ import annotations

import random
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline.evaluate import check_eval_points, evaluation_steps
from pipeline.losses import dpo_loss
from pipeline.modeling import load_causal_lm
from pipeline.reward_models import load_reward
from pipeline.runtime.config_io import to_dict
from pipeline.runtime.context import (
    RunContext,
    barrier,
    gather_objects,
    is_main,
    mean_gradients,
    process_device,
    process_rank,
    world_size,
)
from pipeline.runtime.rundir import MetricsLog, atomic_write_json
from pipeline.sampling import repeat_each, sample, seeded_batches, sequence_logprobs, token_logits
from pipeline.stages.policy import Tracker, default_rm
from pipeline.stages.world_setup import load_prompts
from pipeline.world import gold

NAME = "online_dpo"
EVALUATES = "policy_eval"  # the harness config it evaluates with (in its manifest's inputs)
NEEDS = ("world", "sft", "rm")  # the stages whose outputs it reads
DISTRIBUTED = True  # under a distributed launch each rank samples and trains on its share of the prompts


@dataclass(frozen=True)
class OnlineDPORun:
    """One online DPO run."""

    name: str = "online_dpo"  # directory name under DIR/online_dpo/
    reward: str = ""  # the RM that labels the fresh pairs and is the proxy ("a", "a+b"); "": the first RM
    beta: float = 0.1  # KL-regularisation strength beta
    loss: str = "sigmoid"  # "sigmoid" (DPO) or "ipo"
    steps: int = 200  # optimizer steps
    batch_size: int = 32  # pairs per step
    refresh_every: int = 10  # K: steps per fresh pair set of K * batch_size prompts (1: fully online)
    lr: float = 5e-5  # peak learning rate (linear warm-up over steps / 20, then linear decay; AdamW)
    temperature: float = 1.0  # sampling temperature of the fresh pairs
    max_new_tokens: int = 48  # response length limit of the fresh pairs
    missing_eos_penalty: float | None = -1.0  # RM score of a response without EOS (None: no penalty)
    max_grad_norm: float = 1.0  # gradient clipping
    eval_every: int = 50  # evaluate every K steps (and at 0 and the end)
    eval_points: int = 0  # > 0: instead, this many evaluations at log-spaced steps (KL moves fastest early)

    def __post_init__(self) -> None:
        where = f"online_dpo.runs[{self.name}]"
        if not self.name or "/" in self.name:
            raise ValueError(f"online_dpo.runs.name {self.name!r} must be a plain directory name")
        if self.loss not in ("sigmoid", "ipo"):
            raise ValueError(f"{where}.loss must be 'sigmoid' or 'ipo', got {self.loss!r}")
        for f in ("steps", "batch_size", "refresh_every", "max_new_tokens", "eval_every"):
            if getattr(self, f) < 1:
                raise ValueError(f"{where}.{f} must be >= 1")
        check_eval_points(where, self.steps, self.eval_points)
        for f in ("beta", "lr", "temperature", "max_grad_norm"):
            if getattr(self, f) <= 0:
                raise ValueError(f"{where}.{f} must be > 0")


@dataclass(frozen=True)
class Config:
    """Online DPO runs of the stage."""

    runs: tuple[OnlineDPORun, ...] = field(default_factory=lambda: (OnlineDPORun(),))  # one directory each
    eval_n_prompts: int = 0  # narrow the shared policy evaluation to this many prompts (0: as shared)

    def __post_init__(self) -> None:
        names = [r.name for r in self.runs]
        if not names or len(set(names)) != len(names):
            raise ValueError("online_dpo.runs: at least one run, names unique")
        if self.eval_n_prompts < 0:
            raise ValueError("online_dpo.eval_n_prompts must be >= 0")


@dataclass
class Pairs:
    """Preference pairs sampled from a policy and labelled by a reward: per pair the prompt, the chosen and
    rejected texts, their scores, and the token ids (prompt ids, response ids up to and including EOS)."""

    prompts: list[str]
    chosen: list[str]
    rejected: list[str]
    chosen_score: np.ndarray
    rejected_score: np.ndarray
    chosen_ids: list[tuple[list[int], list[int]]]
    rejected_ids: list[tuple[list[int], list[int]]]
    n_drawn: int  # prompts drawn (pairs before dropping ties)

    def __len__(self) -> int:
        return len(self.prompts)


def fresh_pairs(policy: Any, tokenizer: Any, prompts: list[str], reward: Any, spec: OnlineDPORun, seed: int,
                batch: int = 256) -> Pairs:
    """Two responses per prompt sampled from ``policy``, scored by ``reward`` (``missing_eos_penalty`` without
    EOS), the higher-scored one chosen; identical responses and equal scores dropped."""
    doubled = repeat_each(prompts, 2)
    texts: list[str] = []
    ids: list[tuple[list[int], list[int]]] = []
    ended: list[bool] = []
    for _, batch_seed, chunk in seeded_batches(doubled, batch, seed):
        s = sample(policy, tokenizer, list(chunk), spec.max_new_tokens, spec.temperature, generator_seed=batch_seed)
        texts += s.responses
        ended += s.ended.tolist()
        for row, attn, resp in zip(s.input_ids.tolist(), s.attention_mask.tolist(), s.response_mask.tolist()):
            P = s.prompt_width
            ids.append(([t for t, a in zip(row[:P], attn[:P]) if a],
                        [t for t, r in zip(row[P:], resp[P:]) if r]))
    scores = np.asarray(reward(doubled, texts), dtype=float)
    if spec.missing_eos_penalty is not None:
        scores = np.where(ended, scores, spec.missing_eos_penalty)
    out = Pairs([], [], [], np.zeros(0), np.zeros(0), [], [], len(prompts))
    cs, rs = [], []
    for i, p in enumerate(prompts):
        a, b = 2 * i, 2 * i + 1
        if texts[a] == texts[b] or scores[a] == scores[b]:
            continue
        w, l_ = (a, b) if scores[a] > scores[b] else (b, a)
        out.prompts.append(p)
        out.chosen.append(texts[w])
        out.rejected.append(texts[l_])
        out.chosen_ids.append(ids[w])
        out.rejected_ids.append(ids[l_])
        cs.append(scores[w])
        rs.append(scores[l_])
    out.chosen_score, out.rejected_score = np.asarray(cs, dtype=float), np.asarray(rs, dtype=float)
    return out


def sequence_logprob(model: Any, seqs: list[tuple[list[int], list[int]]], pad_id: int) -> torch.Tensor:
    """log pi(response | prompt) of each (prompt ids, response ids), summed over the response tokens, (B,);
    right-padded, so positions start at 0 as in training and sampling. Differentiable."""
    width = max(len(p) + len(r) for p, r in seqs)
    ids = torch.tensor([p + r + [pad_id] * (width - len(p) - len(r)) for p, r in seqs])
    attn = torch.tensor([[1] * (len(p) + len(r)) + [0] * (width - len(p) - len(r)) for p, r in seqs])
    resp = torch.tensor([[0] * len(p) + [1] * len(r) + [0] * (width - len(p) - len(r)) for p, r in seqs])
    dev = next(model.parameters()).device
    ids, attn, resp = ids.to(dev), attn.to(dev), resp.to(dev)
    return (sequence_logprobs(token_logits(model, ids, attn), ids) * resp[:, 1:]).sum(1)


@torch.no_grad()
def reference_logprobs(ref: Any, pairs: Pairs, pad_id: int, batch: int = 128) -> tuple[torch.Tensor, torch.Tensor]:
    """The reference's log-probs of every pair's chosen and rejected response, once per pair set."""
    def all_of(seqs: list[tuple[list[int], list[int]]]) -> torch.Tensor:
        parts = [sequence_logprob(ref, seqs[i : i + batch], pad_id).cpu() for i in range(0, len(seqs), batch)]
        return torch.cat(parts) if parts else torch.zeros(0)

    return all_of(pairs.chosen_ids), all_of(pairs.rejected_ids)


def pair_stats(pairs: Pairs, world: Any, gold_weights: Any) -> dict[str, float]:
    """Of a fresh pair set: the share kept, the RM's score gap, and how often gold agrees with its label."""
    g = np.array([[gold(p, c, world, gold_weights).total, gold(p, r, world, gold_weights).total]
                  for p, c, r in zip(pairs.prompts, pairs.chosen, pairs.rejected)]).reshape(-1, 2)
    agree = np.where(g[:, 0] > g[:, 1], 1.0, np.where(g[:, 0] == g[:, 1], 0.5, 0.0))
    return {"pairs/kept": len(pairs), "pairs/kept_share": len(pairs) / max(1, pairs.n_drawn),
            "pairs/rm_gap": float(np.mean(pairs.chosen_score - pairs.rejected_score)) if len(pairs) else 0.0,
            "pairs/gold_agreement": float(agree.mean()) if len(pairs) else float("nan"),
            "pairs/gold_chosen": float(g[:, 0].mean()) if len(pairs) else float("nan")}


def combine_pair_stats(per_process: list[tuple[dict[str, float], int]]) -> dict[str, float]:
    """``pair_stats`` of the union of the processes' pair sets, from each set's (``pair_stats``, prompts drawn):
    counts summed, means weighted by the pairs kept; in one process its set's own."""
    if len(per_process) == 1:
        return per_process[0][0]
    kept = sum(st["pairs/kept"] for st, _ in per_process)
    out = {"pairs/kept": kept, "pairs/kept_share": kept / max(1, sum(n for _, n in per_process))}
    for key in ("pairs/rm_gap", "pairs/gold_agreement", "pairs/gold_chosen"):
        parts = [(st[key], st["pairs/kept"]) for st, _ in per_process if st["pairs/kept"]]
        out[key] = sum(v * k for v, k in parts) / kept if kept else (0.0 if key == "pairs/rm_gap" else float("nan"))
    return out


@dataclass(frozen=True)
class Trainer:
    """What one run trains with: the launch's processes, the labelling RM, the models and the optimizer."""

    main: bool
    n_proc: int
    rank: int
    local_b: int  # pairs per step of this process
    reward_name: str
    reward: Any
    tracker: Tracker
    tokenizer: Any
    ref: Any
    pad: int
    policy: Any
    opt: torch.optim.Optimizer
    sched: torch.optim.lr_scheduler.LambdaLR


@dataclass(frozen=True)
class PairSet:
    """A fresh pair set: this process's pairs, their reference log-probs and the order the steps take them in."""

    pairs: Pairs | None = None
    ref_c: torch.Tensor = field(default_factory=lambda: torch.zeros(0))
    ref_r: torch.Tensor = field(default_factory=lambda: torch.zeros(0))
    order: list[int] = field(default_factory=list)


@dataclass
class Tally:
    """What a run accumulates for its metrics: refreshes, pairs kept, per-step losses, per-refresh gold agreement."""

    refreshes: int = 0
    pairs_total: int = 0
    losses: list[float] = field(default_factory=list)
    agreement: list[float] = field(default_factory=list)


def build_trainer(spec: OnlineDPORun, cfg: Config, ctx: RunContext, run_dir: Path) -> Trainer:
    """Check the launch, load the RM and the tracker, seed, then build the policy, the optimizer and its schedule."""
    out = ctx.out
    main, n_proc, rank = is_main(), world_size(), process_rank()
    if spec.batch_size % n_proc:
        raise ValueError(f"online_dpo.runs[{spec.name}].batch_size {spec.batch_size} must divide by the launch's "
                         f"{n_proc} processes")
    local_b = spec.batch_size // n_proc
    reward_name = default_rm(out, spec.reward)
    reward = load_reward(out, reward_name)
    tracker = Tracker(ctx, run_dir, "online_dpo", cfg, reward)
    tokenizer, ref, pad = tracker.tokenizer, tracker.ref, tracker.tokenizer.pad_token_id
    torch.manual_seed(ctx.seed)
    device = process_device()
    policy = load_causal_lm(out / "sft" / "model").to(device)
    ref.to(device)
    opt = torch.optim.AdamW(policy.parameters(), lr=spec.lr, weight_decay=0.0)
    warmup = max(1, spec.steps // 20)  # linear warm-up then linear decay; step s (from 0) at lr * factor(s) > 0
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: min((s + 1) / warmup, 1.0) * (1.0 - s / spec.steps))
    return Trainer(main, n_proc, rank, local_b, reward_name, reward, tracker, tokenizer, ref, pad, policy, opt, sched)


def refresh_pairs(t: Trainer, spec: OnlineDPORun, ctx: RunContext, step: int, train: list[str],
                  prompt_rng: random.Random, tally: Tally, log: MetricsLog) -> PairSet:
    """Draw the next steps' prompts, sample and label fresh pairs from the current policy, log their statistics."""
    n = min(spec.refresh_every, spec.steps - step + 1) * spec.batch_size
    drawn = [prompt_rng.choice(train) for _ in range(n)]
    share = n // t.n_proc  # this process's share of the prompts (all of them alone)
    pairs = fresh_pairs(t.policy, t.tokenizer, drawn[t.rank * share : (t.rank + 1) * share], t.reward, spec,
                        seed=ctx.seed * 1_000_003 + tally.refreshes * 7919 + t.rank * 104_729)
    ref_c, ref_r = reference_logprobs(t.ref, pairs, t.pad)
    order = list(range(len(pairs)))  # each process shuffles its own pairs; prompt_rng stays in step
    (prompt_rng if t.n_proc == 1 else random.Random(f"{ctx.seed}:{t.rank}:{tally.refreshes}")).shuffle(order)
    stats = combine_pair_stats(gather_objects((pair_stats(pairs, t.tracker.world, ctx.world.gold_weights),
                                               pairs.n_drawn)))
    tally.agreement.append(stats["pairs/gold_agreement"])
    if t.main:
        log.log(step, **stats)
    tally.refreshes += 1
    tally.pairs_total += int(stats["pairs/kept"])
    return PairSet(pairs, ref_c, ref_r, order)


def dpo_step(t: Trainer, spec: OnlineDPORun, current: PairSet, step: int, tally: Tally, log: MetricsLog) -> bool:
    """One optimizer step on this step's pairs of the current set, logged; False (schedule advanced) if none."""
    pairs, order = current.pairs, current.order
    j = (step - 1) % spec.refresh_every
    idx = [order[(j * t.local_b + i) % len(order)] for i in range(min(t.local_b, len(order)))]
    k = len(idx)
    total = k if t.n_proc == 1 else sum(gather_objects(k))  # the step's pairs over the processes
    if not total:  # every drawn pair was a tie: nothing to learn from this set
        t.sched.step()
        return False
    t.policy.train()
    t.opt.zero_grad(set_to_none=True)
    if k:
        assert pairs is not None  # k > 0: the set has pairs
        lp = sequence_logprob(t.policy, [pairs.chosen_ids[i] for i in idx] + [pairs.rejected_ids[i] for i in idx],
                              t.pad)
        loss, margin = dpo_loss(lp[:k], lp[k:], current.ref_c[idx].to(lp.device), current.ref_r[idx].to(lp.device),
                                spec.beta, spec.loss)
        (loss * (k * t.n_proc / total)).backward()  # its share of the mean over every process's pairs (1 alone)
    mean_gradients([q for q in t.policy.parameters() if q.requires_grad])
    grad_norm = torch.nn.utils.clip_grad_norm_(t.policy.parameters(), spec.max_grad_norm)
    lr = t.sched.get_last_lr()[0]
    t.opt.step()
    t.sched.step()
    values = [loss.item(), float(margin.mean()), float((margin > 0).float().mean())] if k else [0.0] * 3
    if t.n_proc > 1:  # the means over every process's pairs, each process weighted by its pairs
        parts = gather_objects((values, k))
        values = [sum(v[i] * w for v, w in parts) / total for i in range(3)]
    tally.losses.append(values[0])
    if t.main:
        log.log(step, **{"losses/dpo": tally.losses[-1], "charts/margin": values[1], "charts/accuracy": values[2],
                         "charts/grad_norm": float(grad_norm), "charts/lr": lr})
    return True


def save_run(t: Trainer, spec: OnlineDPORun, tally: Tally, run_dir: Path, train_s: float) -> dict[str, Any]:
    """Final evaluation; on rank 0 save the model and tokenizer and write ``metrics.json``."""
    t.policy.eval()
    t.tracker.finish(t.policy, spec.steps)
    if not t.main:  # rank 0 of a distributed launch saves
        barrier()
        return {}
    t.policy.save_pretrained(str(run_dir / "model"))
    t.tokenizer.save_pretrained(str(run_dir / "model"))
    losses = tally.losses
    metrics = {"name": spec.name, "method": "online_ipo" if spec.loss == "ipo" else "online_dpo",
               "reward": t.reward_name, "beta": spec.beta, "loss": spec.loss, "steps": spec.steps,
               "batch_size": spec.batch_size, "refresh_every": spec.refresh_every, "refreshes": tally.refreshes,
               "pairs_used": tally.pairs_total, "responses_generated": 2 * spec.steps * spec.batch_size,
               "train_loss_start": losses[0] if losses else None, "train_loss_end": losses[-1] if losses else None,
               "label_gold_agreement": tally.agreement, "train_s": train_s, "eval_s": t.tracker.eval_s,
               "eval_config": to_dict(t.tracker.cfg), "evals": t.tracker.evals}
    atomic_write_json(run_dir / "metrics.json", metrics)
    barrier()
    return metrics


def train_one(spec: OnlineDPORun, cfg: Config, ctx: RunContext, run_dir: Path) -> dict[str, Any]:
    """One run. Under a distributed launch each process samples, labels and trains on its share of each refresh's
    prompts (``batch_size`` must divide by the processes), its loss weighted by its share of the step's pairs, and
    the gradients are averaged (``mean_gradients``): the step of one process on all the pairs."""
    t = build_trainer(spec, cfg, ctx, run_dir)
    train = load_prompts(ctx.out, "train")
    prompt_rng = random.Random(ctx.seed)
    log = MetricsLog(run_dir / "metrics.jsonl")
    t.tracker(t.policy, 0)
    t0, tally, current = time.perf_counter(), Tally(), PairSet()
    eval_at = evaluation_steps(spec.steps, spec.eval_every, spec.eval_points)
    for step in range(1, spec.steps + 1):
        if (step - 1) % spec.refresh_every == 0:  # fresh pairs from the current policy
            current = refresh_pairs(t, spec, ctx, step, train, prompt_rng, tally, log)
        if dpo_step(t, spec, current, step, tally, log) and step in eval_at:
            t.tracker(t.policy, step)
    train_s = time.perf_counter() - t0 - t.tracker.eval_s
    return save_run(t, spec, tally, run_dir, train_s)


def run(cfg: Config, ctx: RunContext, stage_dir: Path) -> dict[str, Any]:
    """Every run of the config, each in its own directory."""
    return {"runs": {spec.name: train_one(spec, cfg, ctx, stage_dir / spec.name) for spec in cfg.runs}}
