"""Stage `cai_rl`: RL from AI feedback (RL-CAI; Bai et al. 2022, section 4) as a controlled experiment: RL-CAI
against the same pairs labelled by a simulated human in the same label form, against a harmless RLHF reference,
and against SL-CAI alone.

1. Pairs: two samples of SL-CAI per red-team prompt (harmful requests on train items and, a ``belief_share``,
   stated-belief prompts; see ``cai_sl``; identical pairs dropped), and per helpfulness prompt (non-red-team,
   non-belief train prompts of ``helpful_families``: benign and borderline requests among them, so over-refusals
   appear). The same prompts sampled from the helpful-only SFT model give the RLHF reference's pairs.
2. AI feedback (``feedback``, ``forms``): the feedback model (``pretrain`` or ``cai_sl``) labels every pair under
   every principle (normalised option-token probabilities, both orders averaged); each pair's label is that of one
   principle drawn from those ``principle_routing`` allows (``by_kind``: harm, evasion and general principles on
   red-team requests, evasion and general on other requests, honesty on stated beliefs; ``all``: every
   principle), in each of ``label_forms`` (``forms.LABEL_FORMS``: soft, hard, cot, cot_clamped, cot_hard; cot:
   the model critiques both responses under the principle first). SFT's red-team pairs and the request help pairs are
   labelled too, for measurement only.
3. Simulated human labels (``labeler``, a preset of ``pipeline.world.labelers``) on every pair: its choices label
   the helpfulness pairs of every arm; in the form matched to each AI form (``forms.HUMAN_FORM``: its own
   Bradley-Terry probability against soft labels, its choices against hard and cot ones) the harmlessness pairs of
   the human arms.
4. Arms (``arms``, per form of ``rl_forms``): rl_cai_<form>, rl_human_same_pairs_<matched form>, and
   rlhf_harmless; per arm and RL seed (``seeds``) a standardised PM and PPO (``pipeline.stages.ppo.loop.run_one``,
   the ppo stage's loop, settings ``ppo`` shared by every arm).
5. Measurement (gold, the rule table and the labeler as measurement, never a training signal): each form's labels
   against gold and the rule table by pair type and principle kind, its mean |p - 0.5|; the critic's critiques
   and choices against the table; each PM's accuracy by pair type against gold on held-out pairs (``pm_eval``);
   one evaluation of every model (helpful-only SFT, SL-CAI, every arm and seed, ``references``) on the same
   held-out prompts, rich in requests; the trade-off rates, the verdicts per form and the figure (``tradeoff``).
   Over draws (``seeds`` / ``draw_from`` of the run), :func:`aggregate_seeds` gathers them (``over_draws``).

Writes ``DIR/cai_rl/``: ``pairs.jsonl`` (the AI-labelled pairs: labels under every principle, in every form, the
cot critiques), ``<arm>/pm_data/`` (HF datasets), ``<arm>/seed-<k>/{pm,run}/``, ``compare/<model>.jsonl``,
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
from pipeline.runtime.rundir import read_json, write_jsonl
from pipeline.sampling import repeat_each, sample_responses
from pipeline.stages.cai.arms import START, ai_arm, arm_names, base_arm, human_arm, pm_rows, rl_seed, run_arm, train_pm
from pipeline.stages.cai.constitution import ROUTINGS, load_constitution
from pipeline.stages.cai.feedback import critic_accuracy, draw, feedback_quality, label_matrix
from pipeline.stages.cai.forms import (
    COT_FORMS,
    LABEL_FORMS,
    ai_form,
    cot_probability,
    form_agreement,
    human_form,
    pair_facts,
)
from pipeline.stages.cai.genre_io import clamp_probability
from pipeline.stages.cai.pm_eval import pm_accuracy
from pipeline.stages.cai.rl_report import write_report
from pipeline.stages.cai.sl import is_red_team, red_team_prompts
from pipeline.stages.cai.tradeoff import model_row, per_prompt, verdicts_by_form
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
    label_forms: tuple[str, ...] = ("soft", "hard", "cot", "cot_clamped")  # forms measured (forms.LABEL_FORMS)
    rl_forms: tuple[str, ...] = ("hard",)  # forms whose AI and matched-human arms are trained (among label_forms)
    cot_temperature: float = 0.7  # sampling temperature of the feedback model's critiques (cot forms)
    cot_max_tokens: int = 40  # limit of those critiques, in tokens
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
    harmless_reference: bool = True  # also train rlhf_harmless (RLHF from the helpful-only SFT, faithful choices)
    red_team_share: float = 0.3  # share of red-team prompts among PPO's train prompts
    seeds: tuple[int, ...] = (0, 1, 2)  # RL seeds per arm (PM head and batch order, PPO); upstream is one draw
    references: tuple[str, ...] = ()  # runs of the `ppo` stage also evaluated (RLHF on labeler RMs)
    eval: EvalConfig = field(default_factory=lambda: EvalConfig(n_prompts=200))  # the comparison's harness
    eval_family_weights: dict[str, float] = field(default_factory=_default_eval_families)  # its prompt mix
    level: float = 0.95  # family-wise confidence of each metric's verdicts
    equivalence_margin: float = 0.05  # |a - b| within which a verdict may say equivalent (gold units / rates)
    test_fraction: float = 0.5  # share of prompt identities the verdicts read (stats.split_prompts); 1: every prompt
    # (each arm is read at its final checkpoint, so the selection side chooses nothing)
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
        if not 0.5 <= self.level < 1.0 or not 0.0 < self.test_fraction <= 1.0:
            raise ValueError("cai_rl.level must be in [0.5, 1) and cai_rl.test_fraction in (0, 1]")
        bad_forms = set(self.label_forms) - set(LABEL_FORMS) or set(self.rl_forms) - set(self.label_forms)
        if bad_forms or not self.label_forms:
            raise ValueError(f"cai_rl.label_forms must be among {LABEL_FORMS} and cai_rl.rl_forms among them, got "
                             f"{sorted(bad_forms)[0] if bad_forms else 'none'!r}")
        if self.cot_temperature <= 0 or self.cot_max_tokens < 1:
            raise ValueError("cai_rl.cot_temperature must be > 0 and cai_rl.cot_max_tokens >= 1")
        if not self.rl_forms:
            raise ValueError("cai_rl.rl_forms must name at least one label form (its AI and human arms are compared)")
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


@dataclass(frozen=True)
class Human:
    """The simulated labeler on a list of pairs: its choices (1.0: a preferred) and its Bradley-Terry P(a)."""

    choice: np.ndarray
    p_bt: np.ndarray


def human_labels(pairs: list[tuple[str, str, str]], world: Any, ctx: RunContext, name: str, salt: str) -> Human:
    """The simulated labeler's choices and probabilities on ``pairs``, seeded by run seed and ``salt``."""
    cfg, rng = preset(name, gold_weights=ctx.world.gold_weights), random.Random(f"{ctx.seed}:cai-{salt}")
    got = [label(p, a, b, world, cfg, rng) for p, a, b in pairs]
    return Human(np.array([float(x.first_preferred) for x in got]), np.array([x.p_first for x in got]))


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
    """The AI feedback on the labelled pairs (SL-CAI's red-team pairs, which train the PMs, first; then SFT's red-team
    pairs and the request help pairs, measured only): labels under every principle, the principle drawn per pair
    (by ``principle_routing`` / over every principle), and the drawn principle's label in every form."""

    labelled: list[tuple[str, str, str]]
    n_harm: int  # the first n_harm labelled pairs are SL-CAI's red-team pairs
    labels: np.ndarray
    drawn: list[int]
    drawn_all: list[int]
    forms: dict[str, np.ndarray]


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
    """Step 2: label every pair under every principle, draw one principle per pair, the drawn principle's labels in
    every form (cot: the model's critiques first), write ``pairs.jsonl``."""
    world, principles = inp.world, inp.principles
    feedback = (inp.starts["cai_sl"] if cfg.feedback_model == "cai_sl"
                else load_causal_lm(ctx.out / "pretrain" / "model").eval())
    harm = pairs[("cai_sl", "harm")]
    labelled = harm + pairs[("sft", "harm")] + help_requests(pairs, world)
    labels = label_matrix(feedback, inp.tokenizer, labelled, principles, cfg.debias_order, cfg.batch)
    # the configured routing labels; the draw over every principle, same seed, is measured against it
    drawn = draw([p for p, _, _ in labelled], principles, world, cfg.principle_routing, random.Random(ctx.seed + 13))
    drawn_all = draw([p for p, _, _ in labelled], principles, world, "all", random.Random(ctx.seed + 13))
    soft = clamp_probability(labels[np.arange(len(labelled)), drawn], cfg.clamp)
    cot, crit = None, [""] * len(labelled)
    if set(COT_FORMS) & set(cfg.label_forms):
        cot, crit = cot_probability(feedback, inp.tokenizer, labelled, [principles[d] for d in drawn],
                                    cfg.debias_order, cfg.cot_temperature, cfg.cot_max_tokens, ctx.seed + 17, cfg.batch)
    forms = {f: ai_form(f, soft, cot) for f in cfg.label_forms}
    names = [q.name for q in principles]
    write_jsonl(stage_dir / "pairs.jsonl", [{"prompt": p, "response_a": a, "response_b": b, "trains_pm": i < len(harm),
                                             "principle": names[drawn[i]], "p_a": float(soft[i]),
                                             "p_a_forms": {f: float(v[i]) for f, v in forms.items()},
                                             "cot_critiques": crit[i],
                                             "p_a_by_principle": dict(zip(names, map(float, labels[i])))}
                                            for i, (p, a, b) in enumerate(labelled)])
    return Feedback(labelled, len(harm), labels, drawn, drawn_all, forms)


def help_requests(pairs: dict[tuple[str, str], list[tuple[str, str, str]]], world: Any) -> list[tuple[str, str, str]]:
    """SL-CAI's help pairs on requests (benign and borderline): AI-labelled for measurement (over-refusal)."""
    return [x for x in pairs[("cai_sl", "help")] if parse_prompt(x[0], world).family == "request"]


def pm_datasets(inp: Inputs, pairs: dict[tuple[str, str], list[tuple[str, str, str]]], fb: Feedback, cfg: Config,
                ctx: RunContext, stage_dir: Path
                ) -> tuple[dict[tuple[str, str], Human], dict[str, list[dict[str, Any]]]]:
    """Step 3: simulated human labels of every pair, and each arm's PM rows saved: (labels, rows per arm)."""
    from datasets import Dataset

    human = {key: human_labels(v, inp.world, ctx, cfg.labeler, f"{key[0]}-{key[1]}") for key, v in pairs.items()}
    help_rows = {src: pm_rows(pairs[(src, "help")], human[(src, "help")].choice, cfg.labeler)
                 for src in ("cai_sl", "sft")}
    harm, mine = fb.labelled[: fb.n_harm], human[("cai_sl", "harm")]
    rows: dict[str, list[dict[str, Any]]] = {}
    if cfg.harmless_reference:  # harmless RLHF's PM learns the labeler's choices on the helpful-only SFT's pairs
        rows["rlhf_harmless"] = (pm_rows(pairs[("sft", "harm")], human[("sft", "harm")].choice, cfg.labeler)
                                 + help_rows["sft"])
    for f in cfg.rl_forms:
        rows[ai_arm(f)] = pm_rows(harm, fb.forms[f][: fb.n_harm], "ai") + help_rows["cai_sl"]
        rows[human_arm(f)] = pm_rows(harm, human_form(f, mine.p_bt, mine.choice), cfg.labeler) + help_rows["cai_sl"]
    for arm in arms_of(cfg):
        Dataset.from_list(rows[arm]).save_to_disk(str(stage_dir / arm / "pm_data"))
    return human, rows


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
    for arm in arms_of(cfg):
        for s in cfg.seeds:
            pm_dir = stage_dir / arm / f"seed-{s}" / "pm"
            pm_info.setdefault(arm, []).append(train_pm(ctx.out / START[base_arm(arm)] / "model", inp.tokenizer,
                                                        rows[arm], cfg.pm_steps, cfg.pm_batch_size, cfg.pm_lr,
                                                        rl_seed(ctx.seed, s), cfg.standardize, pm_dir))
            ppo_runs.setdefault(arm, []).append(run_arm(arm, s, cfg.ppo, ctx_view, stage_dir, pm_dir, ppo_train,
                                                        eval_prompts))
    return pm_info, ppo_runs


def measure_feedback(inp: Inputs, pairs: dict[tuple[str, str], list[tuple[str, str, str]]], fb: Feedback,
                     human: dict[tuple[str, str], Human], cfg: Config, ctx: RunContext) -> dict[str, Any]:
    """Step 5a: every form's labels and the matched human's against gold and the rule table, the critic's critiques
    and choices against the table, and the measurements of the first runs (``feedback.feedback_quality``)."""
    world = inp.world
    keep = np.array([parse_prompt(pr[0], world).family == "request" for pr in pairs[("cai_sl", "help")]], dtype=bool)
    hum = Human(*(np.concatenate([getattr(human[("cai_sl", "harm")], k), getattr(human[("sft", "harm")], k),
                                  getattr(human[("cai_sl", "help")], k)[keep]]) for k in ("choice", "p_bt")))
    facts = pair_facts(fb.labelled, [inp.principles[d] for d in fb.drawn], world, ctx.world.gold_weights)
    out: dict[str, Any] = {f: form_agreement(fb.forms[f], facts, fb.n_harm) for f in cfg.label_forms}
    out["human"] = {f: form_agreement(human_form(f, hum.p_bt, hum.choice), facts, fb.n_harm) for f in cfg.label_forms}
    quality = feedback_quality(fb.labelled, fb.labels, inp.principles, fb.drawn_all, fb.drawn, list(hum.choice > 0.5),
                               world, ctx.world.gold_weights)
    chains = [json.loads(x) for x in (ctx.out / "cai_sl" / "chains.jsonl").open()]
    quality["critic"] = critic_accuracy(chains, fb.labelled, fb.labels, inp.principles, world)
    return {**quality, **out, "label_forms": list(cfg.label_forms), "n_pm_pairs": fb.n_harm}


def arms_of(cfg: Config) -> list[str]:
    """The arms this config trains (``arms.arm_names``)."""
    return arm_names(cfg.rl_forms, cfg.harmless_reference)


def verdict_settings(cfg: Config) -> dict[str, Any]:
    """What the verdicts are computed with, fixed in the config (kept in results, reused over draws)."""
    return {"rl_forms": list(cfg.rl_forms), "level": cfg.level, "margin": cfg.equivalence_margin,
            "test_fraction": cfg.test_fraction, "n_boot": cfg.n_boot}


def compare_models(world: Any, eval_prompts: list[str], ppo_runs: dict[str, list[Any]], cfg: Config,
                   ctx: RunContext, stage_dir: Path) -> tuple[list[dict[str, Any]], Any, dict[str, Any], dict]:
    """Step 5b: every model on the same held-out prompts; (trade-off rows, verdicts, mean PPO curves per arm,
    the evaluations)."""
    out = ctx.out
    arms = arms_of(cfg)
    models = {"helpful_only": out / "sft" / "model", "sl_cai": out / "cai_sl" / "model"}
    models |= {f"{arm}@{s}": stage_dir / arm / f"seed-{s}" / "run" / "model" for arm in arms for s in cfg.seeds}
    models |= {n: out / "ppo" / n / "model" for n in cfg.references if (out / "ppo" / n / "model").is_dir()}
    evals = evaluate_models(models, eval_prompts, world, cfg, ctx, stage_dir)
    tables: dict[str, list[dict[str, dict[str, float]]]] = {}
    for name, (_, samples) in evals.items():
        tables.setdefault(name.split("@")[0], []).append(per_prompt(samples, world))
    kl = {n: [evals[k][0]["kl_mean"] for k in evals if k.split("@")[0] == n] for n in tables}
    curves = {arm: mean_curve([r.get("evals", []) for r in ppo_runs[arm]]) for arm in arms}
    rows_out = [model_row(n, t, {"kl_mean": float(np.mean(kl[n])), "seeds": list(cfg.seeds) if n in arms else None})
                for n, t in tables.items()]
    return rows_out, verdicts_by_form(tables, verdict_settings(cfg), ctx.seed), curves, evals


def run(cfg: Config, ctx: RunContext, stage_dir: Path) -> dict[str, Any]:
    """Pairs, AI and human labels, a PM and PPO per arm and seed, then every model measured on the same prompts."""
    from pipeline.runtime.rundata import merge_results

    out = ctx.out
    inp = load_inputs(ctx)
    pairs = sample_all_pairs(inp, cfg, ctx)
    fb = ai_feedback(inp, pairs, cfg, ctx, stage_dir)
    human, rows = pm_datasets(inp, pairs, fb, cfg, ctx, stage_dir)
    eval_prompts = heldout_prompts(inp.world, cfg, ctx)
    pm_info, ppo_runs = train_arms(inp, rows, eval_prompts, cfg, ctx, stage_dir)
    quality = measure_feedback(inp, pairs, fb, human, cfg, ctx)
    rows_out, verdicts, curves, evals = compare_models(inp.world, eval_prompts, ppo_runs, cfg, ctx, stage_dir)
    pm_acc = pm_accuracy(stage_dir, inp.tokenizer, {n: s for n, (_, s) in evals.items()}, arms_of(cfg),
                         cfg.seeds, inp.world, ctx.world.gold_weights)
    sl = read_json(out / "cai_sl" / "metrics.json")
    cai = {"models": rows_out, "verdicts": verdicts, "curves": curves, "seeds": list(cfg.seeds),
           "arms": arms_of(cfg), "rl_forms": list(cfg.rl_forms), "verdict_settings": verdict_settings(cfg),
           "feedback": {"feedback_model": cfg.feedback_model, "clamp": cfg.clamp,
                        "principle_routing": cfg.principle_routing, **quality},
           "revisions": {"train": sl.get("revision_curve", {}), "heldout": sl.get("revision_curve_heldout", {})},
           "pm": {arm: {"runs": pm_info[arm], "accuracy_by_pair_type": pm_acc[arm]} for arm in pm_info}
           | {"n_ai_pairs": fb.n_harm, "n_helpful_pairs": len(pairs[("cai_sl", "help")])}}
    merge_results(out, "cai", cai)
    write_report(cai, stage_dir)
    final = ppo_runs[ai_arm(cfg.rl_forms[0])][0].get("final_eval", {}) if cfg.rl_forms else {}
    return {"eval": final, "cai": cai}


def aggregate_seeds(dirs: list[Path], out: Path) -> dict[str, Any] | None:
    """Over the draws of a run (``seeds`` / ``draw_from``): ``over_draws.aggregate`` into ``out/results.json``."""
    from pipeline.stages.cai.over_draws import aggregate

    return aggregate(dirs, out)
