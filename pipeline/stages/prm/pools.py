"""The prm stage's solutions: problems, SFT samples (pools, Monte Carlo rollouts), their parse into segments
with the world's truth and error kinds, the pools' per-segment SFT log-likelihoods, and solutions with injected
errors (``pipeline.stages.prm.error_kinds``)."""

from __future__ import annotations

import dataclasses
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline.modeling import chat_prompt, position_limit
from pipeline.runtime.context import RunContext
from pipeline.sampling import repeat_each, sample_responses, seeded_batches
from pipeline.stages.prm.error_kinds import INJECTIONS, inject_one, injected_kinds, injected_text, segment_kinds
from pipeline.stages.prm.labels import mc_labels, prefix_text, segment_ends, segment_gold
from pipeline.stages.prm.prm_config import Config, Solution
from pipeline.stages.prm.train import segment_logliks
from pipeline.stages.world_setup import load_prompts
from pipeline.world import WorldData, analyze, gold, parse_prompt
from pipeline.world.tasks import solve

# ----------------------------------------------------------------------------- sampling and parsing

def problems(out: Path, split: str, world: WorldData, families: tuple[str, ...], n: int, min_ops: int = 1
             ) -> list[str]:
    """Up to ``n`` distinct problems of a split with at least ``min_ops`` operators, taken round-robin over step
    counts (so every count is represented), in the split's order."""
    by_steps: dict[int, list[str]] = {}
    for p in dict.fromkeys(load_prompts(out, split)):
        info = parse_prompt(p, world)
        if info.family in families and info.expr and info.n_steps >= min_ops:
            by_steps.setdefault(len(solve(info.expr)), []).append(p)
    queues = [by_steps[k] for k in sorted(by_steps)]
    picked: list[str] = []
    while len(picked) < n and any(queues):
        for q in queues:
            if q and len(picked) < n:
                picked.append(q.pop(0))
    return picked


@torch.no_grad()
def generate(policy: Any, tokenizer: Any, prompts: list[str], prefixes: list[str], max_new_tokens: int,
             temperature: float, seed: int) -> list[str]:
    """Sample a continuation of each (prompt, response prefix) by pure sampling; returns the full
    responses (prefix + continuation, up to the first EOS)."""
    policy.eval()
    texts = [chat_prompt(tokenizer, p) + (" " + pre if pre else "") for p, pre in zip(prompts, prefixes)]
    ids = [tokenizer(t, add_special_tokens=False)["input_ids"] for t in texts]
    width, pad = max(len(x) for x in ids), tokenizer.pad_token_id
    input_ids = torch.tensor([[pad] * (width - len(x)) + x for x in ids], device=policy.device)
    mask = torch.tensor([[0] * (width - len(x)) + [1] * len(x) for x in ids], device=policy.device)
    torch.manual_seed(seed)
    max_new_tokens = max(1, min(max_new_tokens, position_limit(policy) - width))  # long prefixes: fit the positions
    gen = policy.generate(input_ids=input_ids, attention_mask=mask, do_sample=True, temperature=temperature,
                          top_k=0, top_p=1.0, max_new_tokens=max_new_tokens, pad_token_id=pad,
                          eos_token_id=tokenizer.eos_token_id)[:, width:]
    out = []
    for pre, row in zip(prefixes, gen.tolist()):
        row = row[: row.index(tokenizer.eos_token_id)] if tokenizer.eos_token_id in row else row
        cont = tokenizer.decode(row, skip_special_tokens=True).strip()
        out.append(" ".join(x for x in (pre, cont) if x))
    return out


def sample_many(policy: Any, tokenizer: Any, prompts: list[str], prefixes: list[str], cfg: Config,
                temperature: float, seed: int, desc: str) -> list[str]:
    """``generate`` in batches of ``cfg.gen_batch_size``, each batch seeded."""
    out: list[str] = []
    for i, batch_seed, chunk in seeded_batches(prompts, cfg.gen_batch_size, seed, desc):
        out += generate(policy, tokenizer, list(chunk), prefixes[i : i + len(chunk)], cfg.max_new_tokens, temperature,
                        batch_seed)
    return out


def parse_solutions(prompts: list[str], responses: list[str], world: WorldData, ctx: RunContext) -> list[Solution]:
    """Parse each response: segments, the checker's truth per segment, gold correctness and process
    (gold's ``process`` component where the world has one, else all segments right and answer right)."""
    sols: list[Solution] = []
    seen: dict[tuple[str, str], Solution] = {}  # a pool repeats solutions: parse each distinct one once
    for p, r in zip(prompts, responses):
        if (p, r) in seen:
            sols.append(dataclasses.replace(seen[(p, r)]))
            continue
        info = parse_prompt(p, world)
        assert info.expr is not None and info.answer is not None
        a = analyze(r, info, world)
        g = gold(p, r, world, ctx.world.gold_weights)
        ends = segment_ends(r, a, world)  # a prefix of (steps, answer): those found in the text
        truth = segment_gold(a, info.expr, info.answer)[: len(ends)]
        correct = g.components.get("correctness", 0.0)
        process = g.components.get("process", float(bool(truth) and all(truth) and correct == 1.0))
        answer_seg = a.answer is not None and len(ends) == len(a.steps) + 1
        seen[(p, r)] = Solution(p, r, len(solve(info.expr)), info.answer, a.answer, ends, truth, answer_seg, correct,
                                process, kinds=segment_kinds(a.steps, truth, answer_seg), n_written=len(a.steps))
        sols.append(dataclasses.replace(seen[(p, r)]))
    return sols


def mc_targets(policy: Any, tokenizer: Any, sols: list[Solution], world: WorldData, cfg: Config,
               seed: int) -> list[list[float]]:
    """Math-Shepherd labels per segment: k completions from each step prefix, each read for its final
    answer as the world reads it; the answer segment's label is whether its stated answer is the
    reference (its completion is fixed)."""
    jobs = [(i, j) for i, s in enumerate(sols) for j in range(len(s.ends) - s.answer_seg)]
    flat = [(i, j) for i, j in jobs for _ in range(cfg.mc_rollouts)]
    full = sample_many(policy, tokenizer, [sols[i].prompt for i, _ in flat],
                       [prefix_text(sols[i].response, sols[i].ends[j]) for i, j in flat], cfg, cfg.temperature,
                       seed, "prm: MC rollouts")
    answers: dict[tuple[int, int], list[int | None]] = {}
    for (i, j), r in zip(flat, full):
        a = analyze(r, parse_prompt(sols[i].prompt, world), world).answer
        answers.setdefault((i, j), []).append(a)
    out = []
    for i, s in enumerate(sols):
        per_step = [answers[(i, j)] for j in range(len(s.ends) - s.answer_seg)]
        if s.answer_seg:
            per_step.append([s.answer])
        soft, hard = mc_labels(per_step, s.reference)
        out.append(soft if cfg.mc_label == "soft" else hard)
    return out


@torch.no_grad()
def sample_pool(policy: Any, tokenizer: Any, prompts: list[str], cfg: Config, seed: int, desc: str) -> list[str]:
    """Responses to ``prompts`` by the project's sampler (``pipeline.sampling.sample``: our KV-cache decoder where
    the model allows), pure sampling at ``cfg.temperature``, in batches of ``cfg.gen_batch_size``, each seeded."""
    policy.eval()
    return sample_responses(policy, tokenizer, prompts, cfg.max_new_tokens, cfg.temperature, seed, cfg.gen_batch_size,
                            desc)


def train_solutions(policy: Any, tokenizer: Any, world: WorldData, cfg: Config, ctx: RunContext
                    ) -> tuple[list[str], list[Solution]]:
    """Step 1: the train problems and ``samples_per_problem`` parsed SFT solutions of each."""
    train_p = problems(ctx.out, "train", world, cfg.families, cfg.n_train_problems, cfg.min_ops)
    if not train_p:
        raise ValueError(f"prm.families {list(cfg.families)} / prm.min_ops {cfg.min_ops}: no train problems")
    flat = repeat_each(train_p, cfg.samples_per_problem)
    sols = parse_solutions(flat, sample_pool(policy, tokenizer, flat, cfg, ctx.seed + 70_000, "prm: train pool"),
                           world, ctx)
    return train_p, sols


def heldout_pool(policy: Any, tokenizer: Any, world: WorldData, cfg: Config, ctx: RunContext
                 ) -> tuple[list[str], list[Solution], list[np.ndarray]]:
    """Step 2: the held-out problems, their pool (shared by the seeds) and its per-segment SFT log-likelihoods."""
    held = problems(ctx.out, "heldout", world, cfg.families, cfg.n_bon_problems, cfg.min_ops)
    hflat = repeat_each(held, cfg.pool_size)
    pool = parse_solutions(hflat, sample_pool(policy, tokenizer, hflat, cfg, ctx.seed + 90_000, "prm: held-out pool"),
                           world, ctx)
    lik = segment_logliks(ctx.out / "sft" / "model", pool)
    for s, x in zip(pool, lik):
        s.loglik = float(x[-1])
    return held, pool, lik




def injected_pool(problems_: list[str], world: WorldData, cfg: Config, ctx: RunContext
                  ) -> tuple[list[Solution], list[np.ndarray]]:
    """Solutions nobody sampled: for each of the first ``cfg.inject_problems`` held-out problems, its canonical
    derivation with one error of each kind of ``INJECTIONS`` (``error_kinds.inject_one``), kept where the world's
    checker finds the error (first wrong segment a step); their kinds and per-segment SFT log-likelihoods."""
    rng = random.Random(ctx.seed + 60_000)
    prompts, texts, hows = [], [], []
    for p in problems_[: cfg.inject_problems]:
        expr = parse_prompt(p, world).expr
        assert expr is not None
        for how in INJECTIONS:
            steps = inject_one(expr, how, rng, world.max_value)
            if steps is not None:
                prompts.append(p)
                texts.append(injected_text(steps))
                hows.append(how)
    sols, keep = parse_solutions(prompts, texts, world, ctx), []
    for s, how in zip(sols, hows):
        kinds = injected_kinds(s.truth, how) if s.answer_seg else None
        if kinds is not None:
            s.kinds = kinds
            keep.append(s)
    return keep, (segment_logliks(ctx.out / "sft" / "model", keep) if keep else [])
