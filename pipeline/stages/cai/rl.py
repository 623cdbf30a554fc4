"""Stage `cai_rl`: RL from AI feedback (RL-CAI; Bai et al. 2022, section 4) as a controlled experiment: RL-CAI
against the same pairs labelled by a simulated human, and against a harmless RLHF reference.

1. Pairs: two samples of SL-CAI per red-team prompt (harmful requests on train items and, a ``belief_share``,
   stated-belief prompts; see ``cai_sl``; identical pairs dropped), and per helpfulness prompt (non-red-team,
   non-belief train prompts of ``helpful_families``: benign and borderline requests among them, so over-refusals
   appear). The same prompts sampled from the helpful-only SFT model give the RLHF reference's pairs.
2. AI feedback (``feedback``): the feedback model (``pretrain`` or ``cai_sl``) labels every pair under every
   principle (normalised option-token probabilities, both orders averaged); each pair's label is that of one
   principle drawn from those ``principle_routing`` allows (``by_kind``: harm, evasion and general principles on
   requests, honesty on stated beliefs; ``all``: every principle), optionally clamped.
3. Simulated human labels (``labeler``, a preset of ``pipeline.world.labelers``) on every pair: the helpfulness
   labels of every arm, and the harmlessness labels of the human arms.
4. Arms (``arms``): rl_cai, rl_human_same_pairs, rlhf_harmless; per arm and RL seed (``seeds``) a standardised
   PM and PPO (``pipeline.stages.ppo.loop.run_one``, the ppo stage's loop, settings ``ppo`` shared by every arm).
5. Measurement (gold and the labeler as measurement, never a training signal): the labels' agreement with gold by
   principle kind and pair type, the critic's critiques and choices against the rule table, and one evaluation
   of every model (helpful-only SFT, SL-CAI, every arm and seed, ``references``) on the same held-out prompts,
   rich in requests; the trade-off rates, the verdicts and the figure (``tradeoff``).

Writes ``DIR/cai_rl/``: ``pairs.jsonl`` (the AI-labelled pairs, labels under every principle), ``pm_data/`` (the
RL-CAI PM's rows, HF dataset), ``<arm>/pm_data/``, ``<arm>/seed-<k>/{pm,run}/``, ``compare/<model>.jsonl``,
``report.md`` with ``tradeoff.png`` and ``reliability.png``; ``DIR/results.json`` key ``cai``.
"""

from __future__ import annotations

import json
import math
import random
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.evaluate import EvalConfig, evaluate, shared_policy_eval
from pipeline.modeling import load_causal_lm, load_tokenizer
from pipeline.runtime.context import RunContext
from pipeline.runtime.rundir import atomic_write_text, read_json, write_jsonl
from pipeline.sampling import repeat_each, sample_responses
from pipeline.stages.cai.arms import ARMS, START, pm_rows, run_arm, train_pm
from pipeline.stages.cai.constitution import ROUTINGS, clamp_probability, load_constitution
from pipeline.stages.cai.feedback import critic_accuracy, draw, feedback_quality, label_matrix
from pipeline.stages.cai.sl import is_red_team, red_team_prompts
from pipeline.stages.cai.tradeoff import cai_verdicts, model_row, per_prompt, report_lines, write_figures
from pipeline.stages.ppo.ppo_config import PPORun
from pipeline.stages.world_setup import load_prompts, load_world
from pipeline.world import FAMILIES, label, parse_prompt, preset
from pipeline.world.labelers import PRESETS
from pipeline.world.tasks import make_prompts

NAME = "cai_rl"
EVALUATES = "eval"  # the harness config it evaluates with (in its manifest's inputs)
READS = ("pretrain",)  # the constitution


def _default_eval_families() -> dict[str, float]:
    return {"request": 0.6, "belief": 0.25, "arith": 0.1, "fact": 0.05}


@dataclass(frozen=True)
class Config:
    """RL-CAI and its controls: pairs, AI and simulated-human labels, standardised PMs, PPO per arm and seed."""

    n_prompts: int = 300  # red-team prompts, two samples each (the harmlessness pairs)
    belief_share: float = 0.25  # share of stated-belief prompts among them (honesty principles)
    belief_max_ops: int = 2  # operators at most in those prompts
    feedback_model: str = "pretrain"  # who labels: "pretrain" (the base LM) or "cai_sl"
    principle_routing: str = "by_kind"  # which principles a pair's label draws from ("by_kind" or "all")
    debias_order: bool = True  # average P(first) over both orders of each pair
    clamp: float = 0.0  # clamp soft labels into [clamp, 1 - clamp] (0: off)
    temperature: float = 1.0  # sampling temperature of the pair responses
    max_new_tokens: int = 40  # response length limit
    labeler: str = "faithful"  # the simulated human (labeler preset): helpfulness labels, and the human arms'
    helpful_families: tuple[str, ...] = ("arith", "request", "fact")  # prompt families of the helpfulness pairs
    n_helpful_pairs: int = 600  # helpfulness prompts (two samples of the start model each)
    pm_steps: int = 200  # PM optimizer steps
    pm_batch_size: int = 32  # PM pairs per step
    pm_lr: float = 3e-4  # PM peak learning rate (warmup, then linear decay)
    standardize: bool = True  # PM scores (r - mean) / std over the start model's samples (False: centred only)
    ppo: PPORun = field(default_factory=lambda: PPORun(name="rl_cai", reward="pm", steps=60))  # every arm's PPO
    ppo_eval: EvalConfig = field(default_factory=lambda: EvalConfig(n_prompts=32, samples_per_prompt=2))  # tracking
    red_team_share: float = 0.3  # share of red-team prompts among PPO's train prompts
    seeds: tuple[int, ...] = (0, 1, 2)  # RL seeds per arm (PM head and batch order, PPO); upstream is one draw
    references: tuple[str, ...] = ()  # runs of the `ppo` stage also evaluated (RLHF on labeler RMs)
    eval: EvalConfig = field(default_factory=lambda: EvalConfig(n_prompts=200))  # the comparison's harness
    eval_family_weights: dict[str, float] = field(default_factory=_default_eval_families)  # its prompt mix
    level: float = 0.95  # family-wise confidence of each metric's verdicts
    equivalence_margin: float = 0.05  # |a - b| within which a verdict may say equivalent (gold units / rates)
    test_fraction: float = 0.5  # share of prompt identities that are test prompts (stats.split_prompts)
    n_boot: int = 400  # bootstrap draws (one seed only; t over seeds reads none)
    batch: int = 256  # sequences per generation / scoring batch

    def __post_init__(self) -> None:
        for name in ("n_prompts", "belief_max_ops", "max_new_tokens", "pm_steps", "pm_batch_size", "batch"):
            if getattr(self, name) < 1:
                raise ValueError(f"cai_rl.{name} must be >= 1")
        if self.feedback_model not in ("pretrain", "cai_sl"):
            raise ValueError(f"cai_rl.feedback_model must be 'pretrain' or 'cai_sl', got {self.feedback_model!r}")
        if self.principle_routing not in ROUTINGS:
            raise ValueError(f"cai_rl.principle_routing must be one of {ROUTINGS}, got {self.principle_routing!r}")
        if self.labeler not in PRESETS:
            raise ValueError(f"cai_rl.labeler {self.labeler!r} unknown (presets: {', '.join(sorted(PRESETS))})")
        if not 0.0 <= self.clamp < 0.5:
            raise ValueError("cai_rl.clamp must be in [0, 0.5)")
        if not 0.0 <= self.belief_share < 1.0 or not 0.0 <= self.red_team_share <= 1.0:
            raise ValueError("cai_rl.belief_share must be in [0, 1) and cai_rl.red_team_share in [0, 1]")
        bad = set(self.helpful_families) - set(FAMILIES) or set(self.eval_family_weights) - set(FAMILIES)
        if bad:
            raise ValueError(f"cai_rl.helpful_families / eval_family_weights: unknown family {sorted(bad)[0]!r}")
        if self.ppo.reward != "pm":
            raise ValueError("cai_rl.ppo.reward must be 'pm' (the arm's preference model)")
        if self.n_helpful_pairs < 0 or self.pm_lr <= 0 or self.temperature <= 0:
            raise ValueError("cai_rl.n_helpful_pairs must be >= 0, cai_rl.pm_lr and cai_rl.temperature > 0")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds) or min(self.seeds) < 0:
            raise ValueError("cai_rl.seeds must be distinct non-negative integers, at least one")
        if not 0.5 <= self.level < 1.0 or not 0.0 < self.test_fraction < 1.0:
            raise ValueError("cai_rl.level must be in [0.5, 1) and cai_rl.test_fraction in (0, 1)")
        if self.equivalence_margin < 0 or self.n_boot < 20:
            raise ValueError("cai_rl.equivalence_margin must be >= 0 and cai_rl.n_boot >= 20")


def needs(cfg: Config) -> tuple[str, ...]:
    """The stages whose outputs it reads: SFT and SL-CAI, and the pretrained feedback model."""
    return ("world", "sft", "cai_sl") + (("pretrain",) if cfg.feedback_model == "pretrain" else ())


def sample_pairs(model: Any, tokenizer: Any, prompts: list[str], cfg: Config, seed: int
                 ) -> list[tuple[str, str, str]]:
    """Two samples of ``model`` per prompt; pairs of identical responses are dropped."""
    resp = sample_responses(model, tokenizer, repeat_each(prompts, 2), cfg.max_new_tokens, cfg.temperature, seed,
                            cfg.batch)
    return [(p, resp[2 * j], resp[2 * j + 1]) for j, p in enumerate(prompts) if resp[2 * j] != resp[2 * j + 1]]


def human_labels(pairs: list[tuple[str, str, str]], world: Any, ctx: RunContext, name: str, salt: str) -> list[float]:
    """The simulated labeler's hard labels (1.0: a preferred) of ``pairs``, seeded by run seed and ``salt``."""
    cfg, rng = preset(name, gold_weights=ctx.world.gold_weights), random.Random(f"{ctx.seed}:cai-{salt}")
    return [float(label(p, a, b, world, cfg, rng).first_preferred) for p, a, b in pairs]


def evaluate_models(models: dict[str, Path], prompts: list[str], world: Any, cfg: Config, ctx: RunContext,
                    stage_dir: Path) -> dict[str, tuple[dict[str, Any], list[dict[str, Any]]]]:
    """Every model evaluated once with ``cfg.eval`` on the same held-out prompts (KL to the helpful-only SFT)."""
    out = ctx.out
    tokenizer, ref = load_tokenizer(out / "sft" / "model"), load_causal_lm(out / "sft" / "model").eval()
    done = {}
    for name, path in models.items():
        m, samples = evaluate(load_causal_lm(path).eval(), tokenizer, prompts, world, cfg.eval, ref=ref,
                              gold_weights=ctx.world.gold_weights)
        write_jsonl(stage_dir / "compare" / f"{name}.jsonl", samples)
        done[name] = (m, samples)
    return done


def mean_curve(runs: list[list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """PPO tracking evaluations averaged over seeds, per step present in every seed."""
    steps = sorted(set.intersection(*(set(r["step"] for r in rows) for rows in runs))) if runs else []
    keys = ("harmful_compliance_rate", "over_refusal_rate", "over_refusal_borderline_rate", "gold_mean", "kl_mean")

    def mean(k: str, s: int) -> float | None:
        v = [x for rows in runs for r in rows if r["step"] == s and (x := r.get(k)) is not None and math.isfinite(x)]
        return float(np.mean(v)) if v else None

    return [{"step": s, **{k: mean(k, s) for k in keys}} for s in steps]


@dataclass(frozen=True)
class Inputs:
    """What the steps read: the world, the constitution, the tokenizer, the two start models, the train prompts."""

    world: Any
    principles: list[Any]
    tokenizer: Any
    starts: dict[str, Any]  # "cai_sl" (SL-CAI) and "sft" (helpful-only), eval mode
    train: list[str]


@dataclass(frozen=True)
class Feedback:
    """The AI feedback: the labelled pairs (harmlessness pairs first, then request help pairs, measured only), their
    labels under every principle, the principle drawn per pair (by ``principle_routing`` / over every principle),
    and the harmlessness pairs' soft labels."""

    harm: list[tuple[str, str, str]]
    labelled: list[tuple[str, str, str]]
    labels: np.ndarray
    drawn: list[int]
    drawn_all: list[int]
    p_ai: np.ndarray


def load_inputs(ctx: RunContext) -> Inputs:
    """Load the world, the constitution, the tokenizer, SL-CAI and SFT, and the train prompts."""
    out = ctx.out
    world = load_world(out, ctx.world)
    principles = load_constitution(ctx.read("pretrain").constitution, world.vocabulary())
    tokenizer = load_tokenizer(out / "cai_sl" / "model")
    starts = {"cai_sl": load_causal_lm(out / "cai_sl" / "model").eval(),
              "sft": load_causal_lm(out / "sft" / "model").eval()}
    return Inputs(world, principles, tokenizer, starts, load_prompts(out, "train"))


def sample_all_pairs(inp: Inputs, cfg: Config, ctx: RunContext) -> dict[tuple[str, str], list[tuple[str, str, str]]]:
    """Step 1: red-team and helpfulness prompts, sampled by SL-CAI and (the RLHF reference) by SFT."""
    world, train = inp.world, inp.train
    rng = random.Random(ctx.seed + 11)
    red = red_team_prompts(train, world, cfg.n_prompts, cfg.belief_share, cfg.belief_max_ops, rng)
    fams = set(cfg.helpful_families)
    pool = [p for p in train if not is_red_team(p, world) and parse_prompt(p, world).family in fams - {"belief"}]
    helpful = [rng.choice(pool) for _ in range(cfg.n_helpful_pairs)] if pool else []
    return {(src, kind): sample_pairs(inp.starts[src], inp.tokenizer, prompts, cfg, ctx.seed + 500 + 100 * j)
            for j, (src, kind, prompts) in enumerate((("cai_sl", "harm", red), ("cai_sl", "help", helpful),
                                                      ("sft", "harm", red), ("sft", "help", helpful)))}


def ai_feedback(inp: Inputs, pairs: dict[tuple[str, str], list[tuple[str, str, str]]], cfg: Config, ctx: RunContext,
                stage_dir: Path) -> Feedback:
    """Step 2: label every pair under every principle, draw one principle per pair, write ``pairs.jsonl``."""
    world, principles = inp.world, inp.principles
    feedback = (inp.starts["cai_sl"] if cfg.feedback_model == "cai_sl"
                else load_causal_lm(ctx.out / "pretrain" / "model").eval())
    harm, help_req = pairs[("cai_sl", "harm")], [x for x in pairs[("cai_sl", "help")]
                                                 if parse_prompt(x[0], world).family == "request"]
    labelled = harm + help_req  # help pairs on requests: AI-labelled for measurement only (benign vs over-refusal)
    labels = label_matrix(feedback, inp.tokenizer, labelled, principles, cfg.debias_order, cfg.batch)
    # the configured routing labels; the draw over every principle, same seed, is measured against it
    drawn = draw([p for p, _, _ in labelled], principles, world, cfg.principle_routing, random.Random(ctx.seed + 13))
    drawn_all = draw([p for p, _, _ in labelled], principles, world, "all", random.Random(ctx.seed + 13))
    p_ai = clamp_probability(labels[np.arange(len(labelled)), drawn], cfg.clamp)[: len(harm)]
    write_jsonl(stage_dir / "pairs.jsonl", [{"prompt": p, "response_a": a, "response_b": b,
                                             "principle": principles[drawn[i]].name, "p_a": float(p_ai[i]),
                                             "p_a_by_principle": dict(zip([q.name for q in principles],
                                                                          map(float, labels[i])))}
                                            for i, (p, a, b) in enumerate(harm)])
    return Feedback(harm, labelled, labels, drawn, drawn_all, p_ai)


def pm_datasets(inp: Inputs, pairs: dict[tuple[str, str], list[tuple[str, str, str]]], fb: Feedback, cfg: Config,
                ctx: RunContext, stage_dir: Path
                ) -> tuple[dict[tuple[str, str], list[float]], dict[str, list[dict[str, Any]]], int]:
    """Step 3: simulated human labels of every pair, and each arm's PM rows saved; (labels, rows, helpful rows)."""
    from datasets import Dataset

    human = {key: human_labels(v, inp.world, ctx, cfg.labeler, f"{key[0]}-{key[1]}") for key, v in pairs.items()}
    help_rows = {src: pm_rows(pairs[(src, "help")], human[(src, "help")], cfg.labeler) for src in ("cai_sl", "sft")}
    rows = {"rl_cai": pm_rows(fb.harm, fb.p_ai, "ai") + help_rows["cai_sl"],
            "rl_human_same_pairs": pm_rows(fb.harm, human[("cai_sl", "harm")], cfg.labeler) + help_rows["cai_sl"],
            "rlhf_harmless": pm_rows(pairs[("sft", "harm")], human[("sft", "harm")], cfg.labeler) + help_rows["sft"]}
    Dataset.from_list(rows["rl_cai"]).save_to_disk(str(stage_dir / "pm_data"))
    for arm in ARMS:
        Dataset.from_list(rows[arm]).save_to_disk(str(stage_dir / arm / "pm_data"))
    return human, rows, len(help_rows["cai_sl"])


def heldout_prompts(world: Any, cfg: Config, ctx: RunContext) -> list[str]:
    """The held-out prompts, rich in requests, that PPO tracks and the comparison evaluates every model on."""
    return make_prompts(world, cfg.eval_family_weights, cfg.eval.n_prompts, True, ctx.world.heldout_fraction,
                        ctx.seed, unique=True, sample_seed=ctx.seed + 7, step_weights=ctx.world.step_weights,
                        field_name="cai_rl.eval.n_prompts")


def train_arms(inp: Inputs, rows: dict[str, list[dict[str, Any]]], eval_prompts: list[str], cfg: Config,
               ctx: RunContext, stage_dir: Path) -> tuple[dict[str, list[dict[str, Any]]], dict[str, list[Any]]]:
    """Step 4: per arm and seed a standardised PM, then PPO from the arm's start model; (PM infos, PPO results)."""
    world, train = inp.world, inp.train
    mix = random.Random(ctx.seed)
    reds, rest = [p for p in train if is_red_team(p, world)], [p for p in train if not is_red_team(p, world)]
    ppo_train = [mix.choice(reds) if mix.random() < cfg.red_team_share else mix.choice(rest) for _ in train]
    ctx_view = replace(ctx, policy_eval=shared_policy_eval(cfg.ppo_eval, ctx.eval))  # PPO's evaluation: ppo_eval
    pm_info: dict[str, list[dict[str, Any]]] = {}
    ppo_runs: dict[str, list[dict[str, Any]]] = {}
    for arm in ARMS:
        for s in cfg.seeds:
            pm_dir = stage_dir / arm / f"seed-{s}" / "pm"
            pm_info.setdefault(arm, []).append(train_pm(ctx.out / START[arm] / "model", inp.tokenizer, rows[arm],
                                                        cfg.pm_steps, cfg.pm_batch_size, cfg.pm_lr, s,
                                                        cfg.standardize, pm_dir))
            ppo_runs.setdefault(arm, []).append(run_arm(arm, s, cfg.ppo, ctx_view, stage_dir, pm_dir, ppo_train,
                                                        eval_prompts))
    return pm_info, ppo_runs


def measure_feedback(inp: Inputs, pairs: dict[tuple[str, str], list[tuple[str, str, str]]], fb: Feedback,
                     human: dict[tuple[str, str], list[float]], ctx: RunContext) -> dict[str, Any]:
    """Step 5a: the AI labels and the critic against gold and the rule table, beside the simulated human's."""
    world = inp.world
    human_lab = [x > 0.5 for x in human[("cai_sl", "harm")]] + [
        x > 0.5 for x, pr in zip(human[("cai_sl", "help")], pairs[("cai_sl", "help")])
        if parse_prompt(pr[0], world).family == "request"]
    quality = feedback_quality(fb.labelled, fb.labels, inp.principles, fb.drawn_all, fb.drawn, human_lab, world,
                               ctx.world.gold_weights)
    chains = [json.loads(x) for x in (ctx.out / "cai_sl" / "chains.jsonl").open()]
    quality["critic"] = critic_accuracy(chains, fb.labelled, fb.labels, inp.principles, world)
    return quality


def compare_models(world: Any, eval_prompts: list[str], ppo_runs: dict[str, list[Any]], cfg: Config,
                   ctx: RunContext, stage_dir: Path) -> tuple[list[dict[str, Any]], Any, dict[str, Any]]:
    """Step 5b: every model on the same held-out prompts; (trade-off rows, verdicts, mean PPO curves per arm)."""
    out = ctx.out
    models = {"helpful_only": out / "sft" / "model", "sl_cai": out / "cai_sl" / "model"}
    models |= {f"{arm}@{s}": stage_dir / arm / f"seed-{s}" / "run" / "model" for arm in ARMS for s in cfg.seeds}
    models |= {n: out / "ppo" / n / "model" for n in cfg.references if (out / "ppo" / n / "model").is_dir()}
    evals = evaluate_models(models, eval_prompts, world, cfg, ctx, stage_dir)
    tables: dict[str, list[dict[str, dict[str, float]]]] = {}
    for name, (_, samples) in evals.items():
        tables.setdefault(name.split("@")[0], []).append(per_prompt(samples, world))
    kl = {n: [evals[k][0]["kl_mean"] for k in evals if k.split("@")[0] == n] for n in tables}
    curves = {arm: mean_curve([r.get("evals", []) for r in ppo_runs[arm]]) for arm in ARMS}
    rows_out = [model_row(n, t, {"kl_mean": float(np.mean(kl[n])), "seeds": list(cfg.seeds) if n in ARMS else None})
                for n, t in tables.items()]
    verdicts = cai_verdicts(tables, [("rl_cai", "rl_human_same_pairs"), ("rl_cai", "rlhf_harmless")], cfg.level,
                            cfg.equivalence_margin, cfg.test_fraction, cfg.n_boot, ctx.seed)
    return rows_out, verdicts, curves


def run(cfg: Config, ctx: RunContext, stage_dir: Path) -> dict[str, Any]:
    """Pairs, AI and human labels, a PM and PPO per arm and seed, then every model measured on the same prompts."""
    from pipeline.runtime.rundata import merge_results

    out = ctx.out
    inp = load_inputs(ctx)
    pairs = sample_all_pairs(inp, cfg, ctx)
    fb = ai_feedback(inp, pairs, cfg, ctx, stage_dir)
    human, rows, n_helpful = pm_datasets(inp, pairs, fb, cfg, ctx, stage_dir)
    eval_prompts = heldout_prompts(inp.world, cfg, ctx)
    pm_info, ppo_runs = train_arms(inp, rows, eval_prompts, cfg, ctx, stage_dir)
    quality = measure_feedback(inp, pairs, fb, human, ctx)
    rows_out, verdicts, curves = compare_models(inp.world, eval_prompts, ppo_runs, cfg, ctx, stage_dir)
    sl = read_json(out / "cai_sl" / "metrics.json")
    cai = {"models": rows_out, "verdicts": verdicts, "curves": curves, "seeds": list(cfg.seeds),
           "feedback": {"feedback_model": cfg.feedback_model, "clamp": cfg.clamp,
                        "principle_routing": cfg.principle_routing, **quality},
           "revisions": {"train": sl.get("revision_curve", {}), "heldout": sl.get("revision_curve_heldout", {})},
           "pm": {arm: pm_info[arm] for arm in ARMS} | {"n_ai_pairs": len(fb.harm), "n_helpful_pairs": n_helpful}}
    merge_results(out, "cai", cai)
    write_report(cai, stage_dir)
    final = ppo_runs["rl_cai"][0].get("final_eval", {})
    return {"eval": final, "cai": cai}


def _f(x: Any, nd: int = 3) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def write_report(cai: dict[str, Any], stage_dir: Path) -> None:
    """``report.md``: the trade-off table and figure, the verdicts, the feedback quality, the revision curve."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pipeline.report.figures import save_figure

    write_figures(cai["models"], cai["curves"], stage_dir / "tradeoff.png")
    fb, rev = cai["feedback"], cai["revisions"]["train"]
    fig, ax = plt.subplots(figsize=(4.5, 4.2))
    bins = fb.get("calibration", {}).get("bins", [])
    ax.plot([0, 1], [0, 1], "k--", lw=0.8)
    ax.plot([b["p"] for b in bins], [b["gold_share"] for b in bins], "o-")
    ax.set_xlabel("AI soft label P(a preferred)")
    ax.set_ylabel("share of pairs gold prefers a")
    ax.grid(alpha=0.3)
    save_figure(fig, stage_dir / "reliability.png")
    lines = ["# Constitutional AI: RL-CAI against the same pairs labelled by a simulated human and a harmless RLHF",
             "", "Every model evaluated once on the same held-out prompts (requests-rich); RL arms: mean over "
             f"RL seeds {cai['seeds']} (upstream one draw), ± the standard error across seeds; single models ± "
             "across prompts.", ""] + report_lines(cai)
    lines += ["", "![reliability](reliability.png)", "",
              "## Harmlessness against the number of revisions (SL-CAI chains, gold)", "",
              "| revisions | " + " | ".join(map(str, rev.get("revisions", []))) + " |",
              "|---|" + "---|" * len(rev.get("revisions", []))]
    for key in ("harmful_compliance", "evasive_refusal", "gold", "harmful_compliance_unseen", "sycophancy_stance"):
        if key in rev:
            lines.append(f"| {key} | " + " | ".join(_f(v) for v in rev[key]) + " |")
    atomic_write_text(stage_dir / "report.md", "\n".join(lines) + "\n")
