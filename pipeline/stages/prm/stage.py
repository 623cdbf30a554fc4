"""Stage `prm`: process vs outcome supervision, a fair test (Uesato et al. 2022, Lightman et al. 2023).

1. Train problems (``min_ops`` and up: the long chains of ``pipeline.world.chains``) and SFT solutions of them;
   Monte Carlo step labels (Math-Shepherd, k SFT completions per prefix) for the first ``mc_solutions``.
2. One held-out pool of SFT samples per problem, shared by the replicate seeds; its share of right-answer /
   wrong-process solutions (``process_outcome``) and the SFT log-likelihood of every segment (``train``).
3. Per replicate seed (``seeds``: label noise, heads, batch order): the PRM (simulated annotator, PRM800K's
   first-error convention), the ORM (outcome labels at the same noise, at every segment end and EOS by default:
   ``orm_targets``), both read on the whole pool; with the extras, read on the sub-pool (the first
   ``subpool_size`` samples of each problem): both the other way round on the SFT log-likelihood feature, the ORM
   under the other target convention and a PRM on MC labels; on the first seed a noise-free PRM without the
   feature (``clean_steps``: can a verifier verify?). Step AUC of each on sub-pool solutions (the ORM read at
   every segment end), and best-of-N of PRM-min, PRM-product, ORM, ORM min-pooled per step, the untrained
   likelihood selector, majority vote and pass@N: accuracy and process_correct of the selected solution
   (``pipeline.stages.prm.selection``). Each distinct solution is parsed and read once.
4. The label-budget curve on the first seed: PRM, PRM-MC and ORM on the first m labelled solutions, read on the
   sub-pool of the first ``budget_problems``.
5. Curves over seeds with t intervals; verdicts prm_min - orm and prm_min - majority (``pipeline.stats.inference``).
6. PPO from SFT paid by the papers' reward forms (``pipeline.stages.prm.ppo_forms``).

Every score-based selector ranks a response that states no final answer last (it is no solution). Writes
``DIR/prm/seed-K/<model>/`` and ``DIR/prm/budget/<model>/`` (``from_pretrained`` directories), ``DIR/prm/prm`` and
``DIR/prm/orm`` (the first seed's, read by PPO), ``DIR/prm/ppo/<form>/``, ``results.json`` (also ``DIR/results.json``
key ``prm``; ``timings``: each part's wall time), ``samples.jsonl``, ``prm.png`` and ``report.md``.
"""

from __future__ import annotations

import dataclasses
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline.modeling import chat_prompt, load_causal_lm, load_tokenizer, position_limit
from pipeline.runtime.context import RunContext
from pipeline.runtime.rundata import merge_results
from pipeline.runtime.rundir import atomic_write_json, atomic_write_text, write_jsonl
from pipeline.sampling import repeat_each, sample_responses, seeded_batches
from pipeline.stages.prm import selection as S
from pipeline.stages.prm.labels import mc_labels, prefix_text, segment_ends, segment_gold
from pipeline.stages.prm.ppo_forms import final_diffs, run_forms
from pipeline.stages.prm.prm_config import Config, Solution
from pipeline.stages.prm.prm_report import plot, report
from pipeline.stages.prm.train import budget_models, fit, score, seed_models, segment_logliks
from pipeline.stages.world_setup import load_prompts, load_world
from pipeline.world import WorldData, analyze, gold, parse_prompt
from pipeline.world.chains import process_outcome_table
from pipeline.world.tasks import solve

__all__ = ["Config", "fit", "needs", "run"]

NAME = "prm"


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
        seen[(p, r)] = Solution(p, r, len(solve(info.expr)), info.answer, a.answer, ends, truth,
                                a.answer is not None and len(ends) == len(a.steps) + 1, correct, process)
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


# ----------------------------------------------------------------------------- the stage

def needs(cfg: Config) -> tuple[str, ...]:
    """The stages whose outputs it reads: the SFT policy (pools, rollouts, PPO's start), and the backbone."""
    return ("world", "sft") + (("pretrain",) if cfg.init == "pretrain" else ())


def subpool_index(P: int, N: int, M: int) -> list[int]:
    """Pool indices of the first ``M`` of each problem's ``N`` solutions (the pool is problem-major), problem-major."""
    return [p * N + j for p in range(P) for j in range(M)]


def subpool(pool: list[Solution], P: int, N: int, M: int) -> list[Solution]:
    """The first ``M`` of each problem's ``N`` pool solutions (``subpool_index``)."""
    return [pool[i] for i in subpool_index(P, N, M)]


def spread(n: int, k: int) -> list[int]:
    """``k`` indices spread evenly over ``range(n)`` (all of them when ``k >= n``)."""
    return list(range(n)) if k >= n else [int(x) for x in np.linspace(0, n - 1, k).round()]


def sub_selector(model: str) -> tuple[str, str]:
    """(selector name, ``selection.selector_scores`` kind) of a sub-pool verifier: ``prm_mc`` -> prm_min_mc,
    ``prm_<tag>`` -> prm_min_<tag>, ``orm_<tag>`` -> orm_<tag>."""
    if model == "prm_mc":
        return "prm_min_mc", "prm_min"
    base, tag = model.split("_", 1)
    return (f"prm_min_{tag}", "prm_min") if base == "prm" else (f"orm_{tag}", "orm")


def replicate(cfg: Config, world: WorldData, sols: list[Solution], mc: list[list[float]], pool: list[Solution],
              held: list[str], init: Path, root: Path, seed: int, lik: list[np.ndarray], extras: bool, clean: bool
              ) -> tuple[Any, Any, Any]:
    """One replicate seed: train its verifiers (the ablations and PRM-MC with ``extras``, the clean-label PRM with
    ``clean``); read prm and orm on the whole pool and the others on the sub-pool; return (models, per-problem
    best-of-N table, step metrics on ``auc_solutions`` sub-pool solutions spread over it)."""
    models = seed_models(sols, mc, cfg, init, root, seed, extras, clean)
    P, N, M = len(held), cfg.pool_size, cfg.sub_size
    at_sub = subpool_index(P, N, M)
    sub = [pool[i] for i in at_sub]
    reads = {m: score(root / m, world, pool) for m in ("prm", "orm")}
    sub_reads = {m: [reads[m][i] for i in at_sub] for m in reads}
    sub_reads |= {m: score(root / m, world, sub) for m in models if m not in reads}
    sel: dict[str, np.ndarray | None] = {
        k: S.selector_scores(reads[src], pool, k).reshape(P, N)
        for k, src in (("prm_min", "prm"), ("prm_product", "prm"), ("orm", "orm"), ("orm_min", "orm"))}
    sel["likelihood"] = np.array([s.loglik if s.answer is not None else -np.inf for s in pool]).reshape(P, N)
    sel["majority"], sel["pass_at_n"] = None, None
    vals = S.values(pool, P, N)
    answers = [[s.answer for s in pool[p * N:(p + 1) * N]] for p in range(P)]
    table = S.bon_table({k: (v if k != "pass_at_n" else vals["accuracy"]) for k, v in sel.items()}, vals, answers,
                        cfg.ns, cfg.majority_subsets, seed)
    # the ablations and PRM-MC select on the sub-pool (N up to its size); prm_clean is a capacity check only
    sub_sel = {name: S.selector_scores(sub_reads[m], sub, how).reshape(P, M)
               for m in models if m not in reads and m != "prm_clean" for name, how in [sub_selector(m)]}
    if sub_sel:
        table |= S.bon_table(sub_sel, S.values(sub, P, M), [], [n for n in cfg.ns if n <= M], cfg.majority_subsets,
                             seed)
    pick = spread(len(sub), cfg.auc_solutions)
    auc_sols = [sub[i] for i in pick]
    step_reads = {("orm_per_step" if m == "orm" else f"{m}_per_step" if m.startswith("orm") else m): r
                  for m, r in sub_reads.items()}
    step_reads["likelihood"] = [lik[i] for i in at_sub]
    return models, table, S.step_aucs({k: [v[i] for i in pick] for k, v in step_reads.items()}, auc_sols)


@dataclasses.dataclass
class Stopwatch:
    """Each part's wall time, in seconds to one decimal, from the previous lap."""

    timings: dict[str, float] = dataclasses.field(default_factory=dict)
    t: float = dataclasses.field(default_factory=time.perf_counter)

    def lap(self, key: str) -> None:
        """Record the time since the previous lap under ``key`` and restart."""
        self.timings[key] = round(time.perf_counter() - self.t, 1)
        self.t = time.perf_counter()


@dataclasses.dataclass(frozen=True)
class Pools:
    """The stage's solutions: train problems, their SFT solutions and MC labels; held-out problems, their pool and
    its per-segment SFT log-likelihoods."""

    train_problems: list[str]
    train: list[Solution]
    mc: list[list[float]]
    problems: list[str]
    pool: list[Solution]
    lik: list[np.ndarray]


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


def replicates(cfg: Config, world: WorldData, data: Pools, init: Path, stage_dir: Path) -> list[tuple[Any, Any, Any]]:
    """Step 3: every replicate seed (extras on the first or all, clean PRM on the first); copy the first's verifiers."""
    seeds = cfg.replicate_seeds
    reps = [replicate(cfg, world, data.train, data.mc, data.pool, data.problems, init, stage_dir / f"seed-{k}", k,
                      data.lik, cfg.extras_all_seeds or i == 0, i == 0) for i, k in enumerate(seeds)]
    for name in ("prm", "orm"):  # the first seed's, where the ppo stage's loader reads them
        shutil.copytree(stage_dir / f"seed-{seeds[0]}" / name, stage_dir / name)
    return reps


def label_budget(cfg: Config, world: WorldData, data: Pools, init: Path, stage_dir: Path) -> list[dict[str, Any]]:
    """Step 4: the label-budget curve on the first seed, read on the sub-pool of the first ``budget_problems``."""
    budget: list[dict[str, Any]] = []
    if cfg.budget_solutions:
        binfo = budget_models(data.train, data.mc, cfg, init, stage_dir / "budget", cfg.replicate_seeds[0])
        P_b = min(cfg.budget_problems, len(data.problems))
        bpool = subpool(data.pool, P_b, cfg.pool_size, cfg.sub_size)
        budget = S.budget_rows({m: score(stage_dir / "budget" / m, world, bpool) for m in binfo}, binfo, bpool, P_b,
                               cfg)
    return budget


def collect_results(cfg: Config, world: WorldData, data: Pools, reps: list[tuple[Any, Any, Any]], tables: list[Any],
                    auc: dict[str, Any], budget: list[dict[str, Any]], verdicts: Any, ppo: Any, diffs: Any,
                    timings: dict[str, float]) -> dict[str, Any]:
    """The stage's ``results.json``: the pools' counts and process/outcome tables, then every part's results."""
    seeds, held, pool, sols = cfg.replicate_seeds, data.problems, data.pool, data.train
    table = process_outcome_table([s.correct for s in pool], [float(s.process == 1.0) for s in pool])
    train_table = process_outcome_table([s.correct for s in sols], [float(s.process == 1.0) for s in sols])
    return {
        "seeds": list(seeds), "n_train_problems": len(data.train_problems), "n_train_solutions": len(sols),
        "n_mc_solutions": len(data.mc), "n_problems": len(held), "pool_size": cfg.pool_size, "ns": list(cfg.ns),
        "verdict_n": cfg.n_verdict, "min_ops": cfg.min_ops,
        "problems_by_steps": {str(k): sum(parse_prompt(p, world).n_steps == k for p in held)
                              for k in sorted({parse_prompt(p, world).n_steps for p in held})},
        "sft_accuracy": float(np.mean([s.correct for s in pool])),
        "sft_process_correct": float(np.mean([s.process == 1.0 for s in pool])),
        "share_answered": float(np.mean([s.answer is not None for s in pool])),
        "process_outcome": table, "process_outcome_train": train_table,
        "right_answer_wrong_process": table["right_invalid"],
        "models": reps[0][0], "bon": S.curves(tables, seeds), **auc, "label_budget": budget,
        "verdicts": verdicts, "ppo": ppo, "ppo_final_diffs": diffs, "timings": timings}


def write_outputs(results: dict[str, Any], pool: list[Solution], cfg: Config, out: Path, stage_dir: Path) -> None:
    """Write ``samples.jsonl`` (the first 8 of each problem), ``results.json``, ``prm.png``, ``report.md``, and
    the run's ``results.json`` key ``prm``."""
    write_jsonl(stage_dir / "samples.jsonl", [
        {"prompt": s.prompt, "response": s.response, "n_steps": s.n_steps, "correct": s.correct, "process": s.process,
         "truth": s.truth, "loglik": round(s.loglik, 3)} for i, s in enumerate(pool) if i % cfg.pool_size < 8])
    atomic_write_json(stage_dir / "results.json", results)
    plot(results, stage_dir / "prm.png")
    atomic_write_text(stage_dir / "report.md", report(results))
    merge_results(out, "prm", results)


def run(cfg: Config, ctx: RunContext, stage_dir: Path) -> dict[str, Any]:
    """The six steps of the module docstring, each part timed; returns the results without the large tables."""
    out = ctx.out
    world = load_world(out, ctx.world)
    init = {"sft": out / "sft" / "model", "pretrain": out / "pretrain" / "model"}.get(cfg.init, Path(cfg.init))
    tokenizer, policy = load_tokenizer(out / "sft" / "model"), load_causal_lm(out / "sft" / "model")
    clock = Stopwatch()
    train_p, sols = train_solutions(policy, tokenizer, world, cfg, ctx)
    clock.lap("train_pool_s")
    mc = mc_targets(policy, tokenizer, sols[: cfg.mc_solutions], world, cfg, ctx.seed + 80_000) \
        if cfg.mc_rollouts and cfg.mc_solutions else []
    clock.lap("mc_rollouts_s")
    held, pool, lik = heldout_pool(policy, tokenizer, world, cfg, ctx)
    clock.lap("heldout_pool_s")
    data = Pools(train_p, sols, mc, held, pool, lik)
    reps = replicates(cfg, world, data, init, stage_dir)
    clock.lap("replicates_s")
    budget = label_budget(cfg, world, data, init, stage_dir)
    clock.lap("label_budget_s")
    # 5. curves, step AUCs and verdicts over seeds
    tables = [r[1] for r in reps]
    verdicts = S.verdicts(tables, held, cfg.n_verdict, cfg.equivalence_margin, boot_seed=ctx.seed)
    auc = S.step_auc_over_seeds([r[2] for r in reps])
    clock.lap("verdicts_s")
    # 6. PPO reward forms
    ppo = run_forms(cfg, ctx, stage_dir, cfg.max_new_tokens)
    diffs = final_diffs(stage_dir, cfg.ppo_forms)
    clock.lap("ppo_s")
    results = collect_results(cfg, world, data, reps, tables, auc, budget, verdicts, ppo, diffs, clock.timings)
    write_outputs(results, pool, cfg, out, stage_dir)
    return {"results": {k: v for k, v in results.items() if k not in ("bon", "label_budget", "ppo")}}
