"""Stage `prm`: process vs outcome supervision, a fair test (Uesato et al. 2022, Lightman et al. 2023).

1. Train problems (``min_ops`` and up: the long chains of ``pipeline.world.chains``) and SFT solutions of them;
   Monte Carlo step labels (Math-Shepherd, k SFT completions per prefix) for the first ``mc_solutions``; the last
   ``val_problems`` problems' solutions are a validation split (``train.split_val``).
2. One held-out pool of SFT samples per problem, shared by the replicate seeds; its share of right-answer /
   wrong-process solutions (``process_outcome``), the kind of each wrong segment (``error_kinds``: systematic
   misconceptions, slips, operand and answer errors) and the SFT log-likelihood of every segment; and canonical
   derivations of the first ``inject_problems`` with one injected error each (``pools.injected_pool``).
3. Per replicate seed (``seeds``: label noise, heads, batch order): the PRM (simulated annotator, PRM800K's
   first-error convention), the ORM (outcome labels at the same noise, at every segment end and EOS by default:
   ``orm_targets``), both read on the whole pool; with the extras, read on the sub-pool (the first
   ``subpool_size`` samples of each problem): both the other way round on the SFT log-likelihood feature (the
   no-feature learning rate chosen on validation from ``lr_grid`` on the first seed), optionally the ORM under the
   other target convention, and a PRM on MC labels; on the first seed a noise-free PRM without the feature
   (``clean_steps``). Each verifier keeps the steps with the lowest validation loss. Step AUC of each by error
   kind, on sub-pool solutions and on the injected ones (the ORM read at every segment end); best-of-N of
   PRM-min, PRM-product, ORM, ORM min-pooled per step, the untrained likelihood selector, majority vote and
   pass@N: accuracy and process_correct of the selected solution (``pipeline.stages.prm.selection``), and what
   each selects (``selection.selected_shape``). Each distinct solution is parsed and read once.
4. The label-budget curve on the first seed: PRM, PRM-MC and ORM on the first m labelled solutions, read on the
   sub-pool of the first ``budget_problems``.
5. Curves over seeds with t intervals; verdicts (``selection.VERDICT_PAIRS`` at the verdict N, ``NOLIK_PAIRS`` on
   the sub-pool), over problems and seeds as ``seed_inference`` says.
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

from pipeline.modeling import load_causal_lm, load_tokenizer
from pipeline.runtime.context import RunContext
from pipeline.runtime.rundata import merge_results
from pipeline.runtime.rundir import atomic_write_json, atomic_write_text, write_jsonl
from pipeline.stages.prm import selection as S
from pipeline.stages.prm.error_kinds import kind_counts
from pipeline.stages.prm.pools import heldout_pool, injected_pool, mc_targets, train_solutions
from pipeline.stages.prm.ppo_forms import final_diffs, forms_summary, run_forms
from pipeline.stages.prm.prm_config import Config, Solution
from pipeline.stages.prm.prm_report import plot, report
from pipeline.stages.prm.resume import ResumeCache
from pipeline.stages.prm.train import budget_models, fit, score, seed_models
from pipeline.stages.world_setup import load_world
from pipeline.world import WorldData, parse_prompt
from pipeline.world.chains import process_outcome_table

__all__ = ["Config", "fit", "needs", "run"]

NAME = "prm"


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


def sub_selectors(model: str) -> list[tuple[str, str]]:
    """(selector name, ``selection.selector_scores`` kind) of a sub-pool verifier: ``prm_mc`` -> prm_min_mc,
    ``prm_<tag>`` -> prm_min_<tag>, ``orm_<tag>`` -> orm_<tag> (EOS read) and orm_min_<tag> (per step); and each
    as a verifier-weighted vote (prm_vote_<tag>, orm_vote_<tag>, orm_min_vote_<tag>)."""
    if model == "prm_mc":
        return [("prm_min_mc", "prm_min"), ("prm_vote_mc", "prm_min")]
    base, tag = model.split("_", 1)
    if base == "prm":
        return [(f"prm_min_{tag}", "prm_min"), (f"prm_vote_{tag}", "prm_min")]
    return [(f"orm_{tag}", "orm"), (f"orm_min_{tag}", "orm_min"), (f"orm_vote_{tag}", "orm"),
            (f"orm_min_vote_{tag}", "orm_min")]


def is_vote(name: str) -> bool:
    """A verifier-weighted vote selector (``selection.bon_table``'s ``vote``): its scores weigh final answers."""
    return "_vote" in name


def step_name(model: str) -> str:
    """A verifier's name in the step-AUC tables: an ORM's segment reads are its per-step reading."""
    return "orm_per_step" if model == "orm" else f"{model}_per_step" if model.startswith("orm") else model


def replicate(cfg: Config, world: WorldData, data: Pools, init: Path, root: Path, seed: int, extras: bool,
              clean: bool, nolik_lr: float | None) -> tuple[Any, Any, Any, Any]:
    """One replicate seed: train its verifiers (the ablations and PRM-MC with ``extras``, the clean-label PRM with
    ``clean``); read prm and orm on the whole pool and the others on the sub-pool; return (models, per-problem
    best-of-N table, step metrics on ``auc_solutions`` sub-pool solutions spread over it and on the injected
    solutions, what each selector selects: ``selection.selected_shape``)."""
    pool, held = data.pool, data.problems
    models = seed_models(data.train, data.mc, cfg, init, root, seed, extras, clean, nolik_lr)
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
    sel |= {"prm_vote": sel["prm_min"], "orm_vote": sel["orm"], "orm_min_vote": sel["orm_min"], "random": None}
    vals = S.values(pool, P, N)
    answers = [[s.answer for s in pool[p * N:(p + 1) * N]] for p in range(P)]
    table = S.bon_table({k: (v if k != "pass_at_n" else vals["accuracy"]) for k, v in sel.items()}, vals, answers,
                        cfg.ns, cfg.majority_subsets, seed, vote=[k for k in sel if is_vote(k)])
    # the ablations and PRM-MC select on the sub-pool (N up to its size); prm_clean is a capacity check only
    sub_sel: dict[str, np.ndarray | None] = {
        name: S.selector_scores(sub_reads[m], sub, how).reshape(P, M)
        for m in models if m not in reads and m != "prm_clean" for name, how in sub_selectors(m)}
    sub_sel |= {f"{k}_complete": S.complete_only(v.ravel(), sub).reshape(P, M) for k, v in list(sub_sel.items())
                if k.endswith("_nolik") and v is not None and not is_vote(k)}
    if sub_sel:
        sub_answers = [[s.answer for s in sub[p * M:(p + 1) * M]] for p in range(P)]
        table |= S.bon_table(sub_sel | {"random_sub": None}, S.values(sub, P, M), sub_answers,
                             [n for n in cfg.ns if n <= M], cfg.majority_subsets, seed,
                             vote=[k for k in sub_sel if is_vote(k)])
    n_shape = max([n for n in cfg.ns if 4 * n <= M] or [min(cfg.ns)])
    shapes = {k: S.selected_shape(v, sub, P, M, n_shape) for k, v in sub_sel.items() if v is not None
              and not is_vote(k)}
    shapes |= {k: S.selected_shape(v.reshape(P, N)[:, :M], sub, P, M, n_shape) for k, v in sel.items()
               if v is not None and not is_vote(k)}
    pick = spread(len(sub), cfg.auc_solutions)
    step_reads = {step_name(m): [r[i] for i in pick] for m, r in sub_reads.items()}
    step_reads["likelihood"] = [data.lik[at_sub[i]] for i in pick]
    inj_reads = {step_name(m): score(root / m, world, data.injected) for m in models} if data.injected else {}
    if data.injected:
        inj_reads["likelihood"] = data.inj_lik
    return models, table, S.step_aucs(step_reads, [sub[i] for i in pick], inj_reads, data.injected), shapes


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
    injected: list[Solution]  # canonical derivations with one injected error each (error_kinds)
    inj_lik: list[np.ndarray]  # their per-segment SFT log-likelihoods


def replicates(cfg: Config, world: WorldData, data: Pools, init: Path, stage_dir: Path, cache: ResumeCache,
               timings: dict[str, float]) -> list[tuple[Any, ...]]:
    """Step 3: every replicate seed (extras on the first or all, clean PRM on the first), each read back from
    ``cache`` where a run finished it (its wall time then as computed, in ``timings``); copy the first's verifiers."""
    seeds = cfg.replicate_seeds
    reps, lr = [], None
    for i, k in enumerate(seeds):  # the first seed's chosen no-feature learning rate trains the later seeds'
        root = stage_dir / f"seed-{k}"
        rep, timings[f"replicate_seed{k}_s"] = cache.replicate(k, i == 0, lr, root, lambda: replicate(
            cfg, world, data, init, root, k, cfg.extras_all_seeds or i == 0, i == 0, lr))
        reps.append(rep)
        lr = reps[0][0].get("prm_nolik", {}).get("lr")
    for name in ("prm", "orm"):  # the first seed's, where the ppo stage's loader reads them
        shutil.copytree(stage_dir / f"seed-{seeds[0]}" / name, stage_dir / name)
    return reps


def label_budget(cfg: Config, world: WorldData, data: Pools, init: Path, stage_dir: Path,
                 nolik_lr: float | None = None) -> list[dict[str, Any]]:
    """Step 4: the label-budget curve on the first seed (every seed with ``budget_all_seeds``), read on the sub-pool
    of the first ``budget_problems``; without the feature at the no-feature verifiers' ``nolik_lr``."""
    budget: list[dict[str, Any]] = []
    if not cfg.budget_solutions:
        return budget
    P_b = min(cfg.budget_problems, len(data.problems))
    bpool = subpool(data.pool, P_b, cfg.pool_size, cfg.sub_size)
    for k in cfg.replicate_seeds if cfg.budget_all_seeds else cfg.replicate_seeds[:1]:
        root = stage_dir / "budget" / f"seed-{k}"
        binfo = budget_models(data.train, data.mc, cfg, init, root, k, nolik_lr)
        budget += S.budget_rows({m: score(root / m, world, bpool) for m in binfo}, binfo, bpool, P_b, cfg, k)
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
        "pool_error_kinds": kind_table(pool), "train_error_kinds": kind_table(sols),
        "injected_kinds": kind_table(data.injected) if data.injected else {},
        "models": reps[0][0], "models_by_seed": {str(k): r[0] for k, r in zip(seeds, reps)},
        "bon": S.curves(tables, seeds), **auc, "label_budget": budget,
        "label_budget_summary": S.budget_summary(budget), "verdicts": verdicts, "ppo": ppo,
        "ppo_summary": forms_summary(ppo), "ppo_final_diffs": diffs, "timings": timings}


def mean_shapes(per_seed: list[dict[str, dict[str, float]]]) -> dict[str, dict[str, float]]:
    """selector -> ``selection.selected_shape``'s values, mean over the seeds that have the selector."""
    names = list(dict.fromkeys(k for s in per_seed for k in s))
    return {k: {f: float(np.mean([s[k][f] for s in per_seed if k in s])) for f in next(s for s in per_seed
                                                                                   if k in s)[k]} for k in names}


def kind_table(sols: list[Solution]) -> dict[str, Any]:
    """The pool's solutions by the kind of their first wrong segment, and the share with a right answer of each."""
    counts = kind_counts([s.kinds for s in sols])
    first = [next((k for k in s.kinds if k != "right"), "none") for s in sols]
    right = {k: float(np.mean([s.correct for s, f in zip(sols, first) if f == k])) for k in counts}
    return {"n": len(sols), "first_error": counts, "right_answer_share": right}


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


def make_pools(cfg: Config, ctx: RunContext, world: WorldData) -> tuple[Pools, dict[str, float]]:
    """Steps 1-2: the train solutions and MC labels, the held-out pool and the injected solutions; each part's
    wall time."""
    out, clock = ctx.out, Stopwatch()
    tokenizer, policy = load_tokenizer(out / "sft" / "model"), load_causal_lm(out / "sft" / "model")
    train_p, sols = train_solutions(policy, tokenizer, world, cfg, ctx)
    clock.lap("train_pool_s")
    mc = mc_targets(policy, tokenizer, sols[: cfg.mc_solutions], world, cfg, ctx.seed + 80_000) \
        if cfg.mc_rollouts and cfg.mc_solutions else []
    clock.lap("mc_rollouts_s")
    held, pool, lik = heldout_pool(policy, tokenizer, world, cfg, ctx)
    clock.lap("heldout_pool_s")
    injected, inj_lik = injected_pool(held, world, cfg, ctx) if cfg.inject_problems else ([], [])
    clock.lap("injected_s")
    return Pools(train_p, sols, mc, held, pool, lik, injected, inj_lik), clock.timings


def run(cfg: Config, ctx: RunContext, stage_dir: Path) -> dict[str, Any]:
    """The six steps of the module docstring, each part timed; returns the results without the large tables."""
    out = ctx.out
    world = load_world(out, ctx.world)
    init = {"sft": out / "sft" / "model", "pretrain": out / "pretrain" / "model"}.get(cfg.init, Path(cfg.init))
    cache = ResumeCache.for_stage(cfg, ctx, needs(cfg))
    data, pool_timings = cache.pools(lambda: make_pools(cfg, ctx, world))
    clock = Stopwatch(dict(pool_timings))
    held, pool = data.problems, data.pool
    reps = replicates(cfg, world, data, init, stage_dir, cache, clock.timings)
    clock.lap("replicates_s")
    budget = label_budget(cfg, world, data, init, stage_dir, reps[0][0].get("prm_nolik", {}).get("lr"))
    clock.lap("label_budget_s")
    # 5. curves, step AUCs and verdicts over seeds
    tables = [r[1] for r in reps]
    verdicts = S.verdicts(tables, held, cfg.n_verdict, cfg.equivalence_margin, boot_seed=ctx.seed,
                          seed_inference=cfg.seed_inference)
    sub_n = max([n for n in cfg.ns if 4 * n <= cfg.sub_size] or [min(cfg.ns)])
    verdicts += S.verdicts(tables, held, sub_n, cfg.equivalence_margin, boot_seed=ctx.seed, pairs=S.NOLIK_PAIRS,
                           seed_inference=cfg.seed_inference)
    for n, pairs in ((cfg.n_verdict, S.VOTE_PAIRS), (sub_n, S.NOLIK_VOTE_PAIRS)):
        verdicts += S.verdicts(tables, held, n, cfg.equivalence_margin, boot_seed=ctx.seed, pairs=pairs,
                               seed_inference=cfg.seed_inference, tag=" vote")
    auc = S.step_auc_over_seeds([r[2] for r in reps]) | {"selected_shape": mean_shapes([r[3] for r in reps])}
    clock.lap("verdicts_s")
    # 6. PPO reward forms
    ppo = run_forms(cfg, ctx, stage_dir, cfg.max_new_tokens)
    diffs = final_diffs(stage_dir, cfg)
    clock.lap("ppo_s")
    results = collect_results(cfg, world, data, reps, tables, auc, budget, verdicts, ppo, diffs, clock.timings)
    results["resumed"] = list(cache.hits)  # parts read back from prm_cache (their timings as computed)
    write_outputs(results, pool, cfg, out, stage_dir)
    return {"results": {k: v for k, v in results.items() if k not in ("bon", "label_budget", "ppo")}}
