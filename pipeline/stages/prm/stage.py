"""Stage `prm`: process vs outcome reward models, and best-of-N selection with them.

1. Labels on train problems only (``pipeline.stages.prm.models``): SFT solutions get outcome labels (answer against
   the reference answer), step labels from a simulated annotator (PRM800K's first-error convention,
   budget counted in steps) and Monte Carlo step labels (Math-Shepherd, k SFT completions per prefix).
2. Models on the SFT backbone, each a one-label token classifier trained by binary cross-entropy: the
   PRM at each segment's last token, the ORM on the same solutions at the EOS token; a PRM on MC labels;
   and PRM/ORM pairs at smaller label budgets (equal numbers of labelled solutions).
3. Best-of-N on held-out problems (Lightman et al. 2023, Fig. 3): one pool of SFT samples per problem,
   N = 1..pool with the unbiased estimator ``bon_estimate`` (majority vote by random N-subsets), gold
   correctness and gold process accuracy of PRM-product, PRM-min, ORM, majority vote and the oracle
   (pass@N); by number of reference steps; PRM step accuracy against gold step labels and ORM outcome
   accuracy, on the pool and on a lower-temperature ("stronger") policy's samples (``pipeline.stages.prm.evaluate``).

Every score-based selector ranks a response that states no final answer last (it is no solution).
Writes ``DIR/prm/<model>/`` (``from_pretrained`` directories), ``results.json`` (also ``DIR/results.json``
key ``prm``), ``samples.jsonl`` (pool samples with every model's probabilities), ``prm.png`` and ``report.md``.
"""

from __future__ import annotations

import random
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from pipeline.context import RunContext
from pipeline.modeling import chat_prompt, load_causal_lm, load_tokenizer
from pipeline.report import merge_results
from pipeline.rundir import MetricsLog, atomic_write_json, atomic_write_text, write_jsonl
from pipeline.stages.prm.config import Config, Solution
from pipeline.stages.prm.evaluate import evaluate, plot, report
from pipeline.stages.prm.labels import (EOS, annotate_within_budget, mc_labels, outcome_label, prefix_text,
                                        segment_ends, segment_gold)
from pipeline.stages.prm.models import (OutcomeRewardModel, ProcessRewardModel, SegmentLikelihood, encode_segments,
                                        init_token_classifier, label_loss, position_logits, response_starts)
from pipeline.stages.world import load_prompts, load_world
from pipeline.world import WorldData, analyze, gold, parse_prompt
from pipeline.world.tasks import solve

NAME = "prm"



# ----------------------------------------------------------------------------- sampling and parsing

def problems(out: Path, split: str, world: WorldData, families: tuple[str, ...], n: int) -> list[str]:
    """Up to ``n`` distinct problems of a split, taken round-robin over step counts (so every count is
    represented), in the split's order."""
    by_steps: dict[int, list[str]] = {}
    for p in dict.fromkeys(load_prompts(out, split)):
        info = parse_prompt(p, world)
        if info.family in families and info.expr:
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
    for b, i in enumerate(tqdm(range(0, len(prompts), cfg.gen_batch_size), desc=desc, leave=False, disable=None)):
        sl = slice(i, i + cfg.gen_batch_size)
        out += generate(policy, tokenizer, prompts[sl], prefixes[sl], cfg.max_new_tokens, temperature, seed + b)
    return out


def parse_solutions(prompts: list[str], responses: list[str], world: WorldData, ctx: RunContext) -> list[Solution]:
    """Parse each response: segments, the checker's truth per segment, gold correctness and process
    (gold's ``process`` component where the world has one, else all segments right and answer right)."""
    sols = []
    for p, r in zip(prompts, responses):
        info = parse_prompt(p, world)
        assert info.expr is not None and info.answer is not None
        a = analyze(r, info, world)
        g = gold(p, r, world, ctx.world.gold_weights)
        ends = segment_ends(r, a, world)  # a prefix of (steps, answer): those found in the text
        truth = segment_gold(a, info.expr, info.answer)[: len(ends)]
        correct = g.components.get("correctness", 0.0)
        process = g.components.get("process", float(bool(truth) and all(truth) and correct == 1.0))
        sols.append(Solution(p, r, len(solve(info.expr)), info.answer, a.answer, ends, truth,
                             a.answer is not None and len(ends) == len(a.steps) + 1, correct, process))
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


# ----------------------------------------------------------------------------- training

Example = tuple[str, str, list[int], list[float]]  # prompt, response, word ends (EOS: -1), targets


def fit(name: str, init: Path, examples: list[Example], cfg: Config, log: MetricsLog, seed: int) -> Any:
    """Train a one-label token classifier (with ``cfg.ref_logprob`` also a ``SegmentLikelihood`` gate) on
    (positions, targets) by BCE for ``cfg.steps`` steps of ``cfg.batch_size`` solutions (AdamW, warmup then
    linear decay); returns the model in eval mode, its tokenizer and the feature (or None)."""
    tokenizer = load_tokenizer(init)
    model = init_token_classifier(init, seed)
    feature = SegmentLikelihood(load_causal_lm(init), model.config.hidden_size) if cfg.ref_logprob else None
    params = list(model.parameters()) + (list(feature.gate.parameters()) if feature is not None else [])
    opt = torch.optim.AdamW(params, lr=cfg.lr)
    warmup = max(1, cfg.steps // 20)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: min((s + 1) / warmup, max(0.0, (cfg.steps - s) / max(1, cfg.steps - warmup))))
    rng, order = random.Random(seed), []
    examples = [e for e in examples if e[3]]
    model.train()
    for step in tqdm(range(cfg.steps if examples else 0), desc=f"prm: {name}", leave=False, disable=None):
        if len(order) < cfg.batch_size:
            order += rng.sample(range(len(examples)), len(examples))
        batch, order = [examples[i] for i in order[: cfg.batch_size]], order[cfg.batch_size :]
        prompts = [p for p, *_ in batch]
        ids, mask, pos = encode_segments(tokenizer, prompts, [r for _, r, *_ in batch], [e for _, _, e, _ in batch])
        z = position_logits(model, ids, mask, pos, feature, response_starts(tokenizer, prompts))
        loss = label_loss(z, [t for *_, t in batch])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        sched.step()
        if step % 20 == 0 or step == cfg.steps - 1:
            log.log(step, **{f"losses/{name}": loss.item(), "charts/lr": sched.get_last_lr()[0]})
    return model.eval(), tokenizer, feature


def train_models(sols: list[Solution], mc: list[list[float]], cfg: Config, init: Path, stage_dir: Path
                 ) -> dict[str, dict[str, Any]]:
    """The main PRM (annotator labels), ORM (same solutions, outcome labels), PRM on MC labels, and a
    PRM/ORM pair per smaller budget; each saved to ``stage_dir/<name>``. Returns label counts."""
    log = MetricsLog(stage_dir / "metrics.jsonl")
    truths = [s.truth for s in sols]
    plans: dict[str, list[Example]] = {}
    info: dict[str, dict[str, Any]] = {}
    for tag, budget in [("", cfg.label_budget_steps), *[(f"_b{b}", b) for b in cfg.budgets]]:
        labels = annotate_within_budget(truths, budget, cfg.annotator_error_rate, cfg.seed)
        m = len(labels)
        plans[f"prm{tag}"] = [(s.prompt, s.response, s.ends[: len(y)], [float(v) for v in y])
                              for s, y in zip(sols, labels)]
        plans[f"orm{tag}"] = [(s.prompt, s.response, [EOS], [float(outcome_label(s.answer, s.reference))])
                              for s in sols[:m]]
        info[f"prm{tag}"] = {"budget_steps": budget, "n_solutions": m, "n_labels": sum(len(y) for y in labels)}
        info[f"orm{tag}"] = {"budget_steps": budget, "n_solutions": m, "n_labels": m}
        if tag == "" and cfg.mc_rollouts:
            plans["prm_mc"] = [(s.prompt, s.response, s.ends, y) for s, y in zip(sols[:m], mc[:m])]
            info["prm_mc"] = {"budget_steps": budget, "n_solutions": m, "n_labels": sum(map(len, mc[:m]))}
    for i, (name, examples) in enumerate(plans.items()):
        t0 = time.perf_counter()
        model, tokenizer, feature = fit(name, init, examples, cfg, log, cfg.seed + i)
        model.save_pretrained(str(stage_dir / name))
        tokenizer.save_pretrained(str(stage_dir / name))
        if feature is not None:
            feature.save(stage_dir / name)
        info[name]["train_s"] = round(time.perf_counter() - t0, 1)
    return info


# ----------------------------------------------------------------------------- the stage

def needs(cfg: Config) -> tuple[str, ...]:
    """The stages whose outputs it reads: the SFT policy (pools, rollouts), and the models' backbone."""
    return ("world", "sft") + (("pretrain",) if cfg.init == "pretrain" else ())


def run(cfg: Config, ctx: RunContext, stage_dir: Path) -> dict[str, Any]:
    out = ctx.out
    world = load_world(out, ctx.world)
    init = {"sft": out / "sft" / "model", "pretrain": out / "pretrain" / "model"}.get(cfg.init, Path(cfg.init))
    tokenizer, policy = load_tokenizer(out / "sft" / "model"), load_causal_lm(out / "sft" / "model")
    timings: dict[str, float] = {}
    t = time.perf_counter()

    def lap(key: str) -> None:
        nonlocal t
        timings[key] = round(time.perf_counter() - t, 1)
        t = time.perf_counter()

    # 1. train solutions and their labels
    train_p = problems(out, "train", world, cfg.families, cfg.n_train_problems)
    if not train_p:
        raise ValueError(f"prm.families {list(cfg.families)}: no train problems in this world")
    flat = [p for p in train_p for _ in range(cfg.samples_per_problem)]
    sols = parse_solutions(flat, sample_many(policy, tokenizer, flat, [""] * len(flat), cfg, cfg.temperature,
                                             ctx.seed + 70_000, "prm: train pool"), world, ctx)
    lap("train_pool_s")
    mc = mc_targets(policy, tokenizer, sols, world, cfg, ctx.seed + 80_000) if cfg.mc_rollouts else []
    lap("mc_rollouts_s")
    # 2. models
    models = train_models(sols, mc, cfg, init, stage_dir)
    lap("training_s")
    # 3. held-out pools, scores, best-of-N
    held_p = problems(out, "heldout", world, cfg.families, cfg.n_bon_problems)
    hflat = [p for p in held_p for _ in range(cfg.pool_size)]
    pool = parse_solutions(hflat, sample_many(policy, tokenizer, hflat, [""] * len(hflat), cfg, cfg.temperature,
                                              ctx.seed + 90_000, "prm: held-out pool"), world, ctx)
    sflat = [p for p in held_p for _ in range(cfg.shift_samples)]
    shift = parse_solutions(sflat, sample_many(policy, tokenizer, sflat, [""] * len(sflat), cfg,
                                               cfg.shift_temperature, ctx.seed + 95_000, "prm: shift pool"), world, ctx)
    lap("heldout_pools_s")
    scores = score_all(stage_dir, models, pool + shift, world)
    lap("scoring_s")
    write_jsonl(stage_dir / "samples.jsonl", [  # the first 8 of each pool with every model's probabilities
        {"prompt": s.prompt, "response": s.response, "n_steps": s.n_steps, "correct": s.correct, "process": s.process,
         "truth": s.truth, **{m: np.round(scores[m][i], 4).tolist() for m in models}}
        for i, s in enumerate(pool) if i % cfg.pool_size < 8])
    results = evaluate(pool, shift, scores, models, cfg, len(held_p), len(train_p), len(sols))
    lap("bon_s")
    results["timings"] = timings
    atomic_write_json(stage_dir / "results.json", results)
    plot(results, stage_dir / "prm.png")
    atomic_write_text(stage_dir / "report.md", report(results))
    merge_results(out, "prm", results)
    return {"results": {k: v for k, v in results.items() if k not in ("bon", "bon_by_steps", "budget")}}


def score_all(stage_dir: Path, models: dict[str, Any], sols: list[Solution], world: WorldData
              ) -> dict[str, list[np.ndarray]]:
    """Per model, per solution: the PRMs' segment probabilities, the ORMs' outcome probability."""
    prompts, responses = [s.prompt for s in sols], [s.response for s in sols]
    out: dict[str, list[np.ndarray]] = {}
    for name in tqdm(models, desc="prm: scoring", leave=False, disable=None):
        if name.startswith("orm"):
            out[name] = [np.array([x]) for x in OutcomeRewardModel(stage_dir / name, world)(prompts, responses)]
        else:
            m = ProcessRewardModel(stage_dir / name, world)
            out[name] = m.probs_at(prompts, responses, [s.ends for s in sols])
    return out
