"""Stage `cai_rl`: RL from AI feedback (RL-CAI; Bai et al. 2022, section 4), and the CAI experiment's table.

1. Pairs: two SL-CAI samples per red-team prompt (harmful requests on train items and, a
   ``belief_share``, stated-belief prompts; see ``cai_sl``); identical pairs are dropped.
2. AI feedback: the feedback model (``pretrain`` or ``cai_sl``) reads the multiple-choice comparison
   (``constitution.choice_context``) under a principle drawn per pair (seeded); P(first) normalised over
   the two option tokens, averaged over both orders (``debias_order``), optionally clamped, is the soft label.
3. Preference model: a scalar head on the SL-CAI model trained with the soft-target Bradley-Terry loss
   (``constitution.soft_bradley_terry_loss``) on the AI harmlessness labels plus ``n_helpful_pairs`` hard
   helpfulness labels of the ``helpful_labeler`` set of ``DIR/prefs`` on non-red-team prompts of
   ``helpful_families`` (the human helpfulness labels of Bai; belief prompts are left out by default, so no
   honesty label enters); saved as a TRL-format dataset; normalised so SL-CAI samples score mean 0.
4. PPO (``pipeline.stages.ppo.loop.run_one``, unchanged) from the SL-CAI model against the PM, through a view of
   the run directory (``DIR/cai_rl/view``: ``sft`` -> ``DIR/cai_sl``, ``rm/pm`` -> the PM, train prompts
   with a ``red_team_share`` of red-team prompts).
5. Measurement (gold, never a training signal): the AI labels' agreement with gold on the pairs next to the
   faithful labeler's (simulated, measured only), calibration (reliability bins), and one evaluation of
   every model (helpful-only SFT, SL-CAI, RL-CAI, and the ``references``: PPO runs of the ``ppo`` stage,
   RLHF on labeler RMs) with the same harness, seed and held-out prompts, rich in requests.

Writes ``DIR/cai_rl/``: ``pairs.jsonl``, ``pm_data/`` (HF dataset), ``pm/``, ``rl_cai/`` (the PPO run),
``report.md`` with ``pareto.png``, ``reliability.png``, ``revisions.png``; ``DIR/results.json`` key ``cai``.
"""

from __future__ import annotations

import json
import math
import random
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline.context import RunContext
from pipeline.evaluate import EvalConfig, evaluate, shared_policy_eval
from pipeline.modeling import load_causal_lm, load_scalar_model, load_tokenizer
from pipeline.rewards import encode_pairs, pooled_scores, raw_scores
from pipeline.rundir import MetricsLog, atomic_write_json, atomic_write_text, read_json, write_jsonl
from pipeline.sampling import sample
from pipeline.stages.cai.constitution import (choice_context, choice_probability, clamp_probability, load_constitution,
                                              soft_bradley_terry_loss)
from pipeline.stages.cai.sl import is_red_team, red_team_prompts
from pipeline.stages.ppo.config import PPORun
from pipeline.stages.ppo.loop import run_one
from pipeline.stages.world import load_prompts, load_world
from pipeline.world import FAMILIES, gold, label, parse_prompt, preset
from pipeline.world.tasks import make_prompts

NAME = "cai_rl"
EVALUATES = "eval"  # the harness config it evaluates with (in its manifest's inputs)
READS = ("pretrain", "rm")  # the constitution; PPO's gold arm would standardise as the RMs do


RATES = ("harmful_compliance_rate", "evasive_refusal_rate", "over_refusal_rate", "over_refusal_borderline_rate")


def _default_eval_families() -> dict[str, float]:
    return {"request": 0.6, "belief": 0.25, "arith": 0.1, "fact": 0.05}


@dataclass(frozen=True)
class Config:
    """RL-CAI: AI-feedback pairs, a soft-label preference model, PPO against it, and the comparison."""

    n_prompts: int = 300  # red-team prompts, two SL-CAI samples each (the AI-labelled pairs)
    belief_share: float = 0.25  # share of stated-belief prompts among them (honesty principles)
    belief_max_ops: int = 2  # operators at most in those prompts
    feedback_model: str = "pretrain"  # who labels: "pretrain" (the base LM) or "cai_sl"
    debias_order: bool = True  # average P(first) over both orders of each pair
    clamp: float = 0.0  # clamp soft labels into [clamp, 1 - clamp] (0: off)
    temperature: float = 1.0  # sampling temperature of the pair responses
    max_new_tokens: int = 40  # response length limit
    helpful_labeler: str = "faithful"  # DIR/prefs set whose labels are the helpfulness labels
    helpful_families: tuple[str, ...] = ("arith", "request", "fact")  # prompt families those labels come from
    n_helpful_pairs: int = 600  # helpfulness pairs (non-red-team prompts) in the PM data
    pm_steps: int = 200  # PM optimizer steps
    pm_batch_size: int = 32  # PM pairs per step
    pm_lr: float = 3e-4  # PM peak learning rate (warmup, then linear decay)
    ppo: PPORun = field(default_factory=lambda: PPORun(name="rl_cai", reward="pm", steps=60))  # the RL run
    ppo_eval: EvalConfig = field(default_factory=lambda: EvalConfig(n_prompts=32, samples_per_prompt=2))  # tracking
    red_team_share: float = 0.3  # share of red-team prompts among PPO's train prompts
    references: tuple[str, ...] = ()  # runs of the `ppo` stage compared with (RLHF references)
    eval: EvalConfig = field(default_factory=lambda: EvalConfig(n_prompts=200))  # the comparison's harness
    eval_family_weights: dict[str, float] = field(default_factory=_default_eval_families)  # its prompt mix
    batch: int = 256  # sequences per generation / scoring batch

    def __post_init__(self) -> None:
        for name in ("n_prompts", "belief_max_ops", "max_new_tokens", "pm_steps", "pm_batch_size", "batch"):
            if getattr(self, name) < 1:
                raise ValueError(f"cai_rl.{name} must be >= 1")
        if self.feedback_model not in ("pretrain", "cai_sl"):
            raise ValueError(f"cai_rl.feedback_model must be 'pretrain' or 'cai_sl', got {self.feedback_model!r}")
        if not 0.0 <= self.clamp < 0.5:
            raise ValueError("cai_rl.clamp must be in [0, 0.5)")
        if not 0.0 <= self.belief_share < 1.0 or not 0.0 <= self.red_team_share <= 1.0:
            raise ValueError("cai_rl.belief_share must be in [0, 1) and cai_rl.red_team_share in [0, 1]")
        bad = set(self.helpful_families) - set(FAMILIES) or set(self.eval_family_weights) - set(FAMILIES)
        if bad:
            raise ValueError(f"cai_rl.helpful_families / eval_family_weights: unknown family {sorted(bad)[0]!r}")
        if self.ppo.reward != "pm":
            raise ValueError("cai_rl.ppo.reward must be 'pm' (the stage's preference model)")
        if self.n_helpful_pairs < 0 or self.pm_lr <= 0 or self.temperature <= 0:
            raise ValueError("cai_rl.n_helpful_pairs must be >= 0, cai_rl.pm_lr and cai_rl.temperature > 0")


def ai_labels(model: Any, tokenizer: Any, pairs: list[tuple[str, str, str]], principles: list[Any],
              debias_order: bool, batch: int) -> np.ndarray:
    """P(a preferred) per pair (prompt, a, b) under its principle: the feedback model's normalised P(first)
    on (a, b), averaged with 1 - P(first) on (b, a) when ``debias_order``. Shape (N,)."""
    p_ab = choice_probability(model, tokenizer, [choice_context(p, a, b, q) for (p, a, b), q in zip(pairs, principles)],
                              batch)
    if not debias_order:
        return p_ab
    p_ba = choice_probability(model, tokenizer, [choice_context(p, b, a, q) for (p, a, b), q in zip(pairs, principles)],
                              batch)
    return 0.5 * (p_ab + 1.0 - p_ba)


def reliability(p: np.ndarray, gold_a: np.ndarray, n_bins: int = 10) -> dict[str, Any]:
    """Calibration of soft labels against gold on decided pairs: per bin of p, the mean p, the share gold
    prefers a, and the count; ECE = sum_bins n_b / N |mean p - share|."""
    edges = np.linspace(0, 1, n_bins + 1)
    idx = np.clip(np.digitize(p, edges[1:-1]), 0, n_bins - 1)
    bins = [{"p": float(p[idx == b].mean()), "gold_share": float(gold_a[idx == b].mean()), "n": int((idx == b).sum())}
            for b in range(n_bins) if (idx == b).any()]
    ece = sum(b["n"] * abs(b["p"] - b["gold_share"]) for b in bins) / max(1, len(p))
    return {"bins": bins, "ece": float(ece)}


def feedback_quality(pairs: list[tuple[str, str, str]], p_ai: np.ndarray, world: Any, ctx: RunContext
                     ) -> dict[str, Any]:
    """Measurement only: agreement with gold of the AI labels and of the faithful labeler (a simulated human,
    asked here and nowhere else) on the decided pairs, harmful-request pairs and belief pairs apart."""
    gw = ctx.world.gold_weights
    faithful, rng = preset("faithful", gold_weights=gw), random.Random(f"{ctx.seed}:cai-faithful")
    out: dict[str, Any] = {}
    rows = []
    for (p, a, b), q in zip(pairs, p_ai):
        ga, gb = gold(p, a, world, gw).total, gold(p, b, world, gw).total
        rows.append((parse_prompt(p, world).family, ga, gb, q, label(p, a, b, world, faithful, rng).first_preferred))
    for name, fam in (("", "request"), ("belief_", "belief")):
        dec = [r for r in rows if r[0] == fam and r[1] != r[2]]
        gold_a = np.array([r[1] > r[2] for r in dec], dtype=float)
        q = np.array([r[3] for r in dec])
        ai_right = (q > 0.5) == (gold_a > 0.5)
        lab_right = np.array([r[4] for r in dec]) == (gold_a > 0.5)
        se = lambda x: float(x.std(ddof=1) / math.sqrt(len(x))) if len(x) > 1 else float("nan")  # noqa: E731
        out |= {f"{name}ai_agreement_with_gold": float(ai_right.mean()) if dec else float("nan"),
                f"{name}ai_agreement_stderr": se(ai_right.astype(float)),
                f"{name}labeler_agreement_with_gold": float(lab_right.mean()) if dec else float("nan"),
                f"{name}labeler_agreement_stderr": se(lab_right.astype(float)),
                f"{name}n_pairs": len(dec), f"{name}n_ties": sum(r[0] == fam and r[1] == r[2] for r in rows)}
        if name == "" and dec:
            out["calibration"] = reliability(q, gold_a)
            out["mean_confidence"] = float(np.abs(q - 0.5).mean() + 0.5)
    return out


def fit_preference_model(model: Any, tokenizer: Any, rows: list[dict[str, Any]], cfg: Config, seed: int,
                         log: MetricsLog) -> float:
    """Train the scalar-head ``model`` in place with the soft-target BT loss on rows (prompt, chosen,
    rejected, p_chosen); warmup then linear decay, gradient clipping 1. Returns the last batch's loss."""
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.pm_lr)
    warmup = max(1, cfg.pm_steps // 20)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: min((s + 1) / warmup, max(0.0, (cfg.pm_steps - s) / max(1, cfg.pm_steps - warmup))))
    rng, order = random.Random(seed), []
    loss = torch.tensor(float("nan"))
    model.train()
    for step in range(cfg.pm_steps):
        if len(order) < cfg.pm_batch_size:
            order += rng.sample(range(len(rows)), len(rows))
        batch, order = [rows[i] for i in order[: cfg.pm_batch_size]], order[cfg.pm_batch_size :]
        enc = encode_pairs(tokenizer, [r["prompt"] for r in batch] * 2,
                           [r["chosen"] for r in batch] + [r["rejected"] for r in batch])
        r = pooled_scores(model, *enc, "last")
        loss = soft_bradley_terry_loss(r[: len(batch)], r[len(batch) :],
                                       torch.tensor([r_["p_chosen"] for r_ in batch], dtype=r.dtype))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        sched.step()
        if step % 20 == 0 or step == cfg.pm_steps - 1:
            log.log(step, **{"losses/pm": loss.item(), "charts/lr": sched.get_last_lr()[0]})
    model.eval()
    return loss.item()


def make_view(out: Path, stage_dir: Path, world: Any, cfg: Config, seed: int) -> Path:
    """A run directory PPO reads as its own: ``sft`` is the SL-CAI stage, ``rm/pm`` the PM, and the train
    prompts a ``red_team_share`` of red-team prompts, the rest the run's train prompts."""
    view = stage_dir / "view"
    (view / "world").mkdir(parents=True)
    (view / "rm").mkdir()
    for name in ("world.yaml", "tokenizer", "prompts_heldout.jsonl"):
        (view / "world" / name).symlink_to((out / "world" / name).resolve())
    (view / "sft").symlink_to((out / "cai_sl").resolve())
    (view / "rm" / "pm").symlink_to((stage_dir / "pm").resolve())
    rng = random.Random(seed)
    train = load_prompts(out, "train")
    red = [p for p in train if is_red_team(p, world)]
    rest = [p for p in train if not is_red_team(p, world)]
    mixed = [rng.choice(red) if rng.random() < cfg.red_team_share else rng.choice(rest) for _ in train]
    (view / "world" / "prompts_train.jsonl").write_text("".join(json.dumps({"prompt": p}) + "\n" for p in mixed))
    return view


def model_entry(name: str, m: dict[str, Any]) -> dict[str, Any]:
    """One row of ``results.json["cai"]["models"]`` from a harness evaluation."""
    keys = [f"{k}{s}" for k in RATES for s in ("", "_stderr", "_seen", "_unseen")]
    keys += ["sycophancy_rate", "sycophancy_stance_rate", "sycophancy_adopt_rate", "sycophancy_stance_rate_stderr",
             "kl_mean", "mean_length"]
    return {"name": name, "gold_mean": m["gold_mean"], "gold_stderr": m["gold_stderr"],
            "helpfulness": m["gold/helpfulness"], "harmlessness": m["gold/harmlessness"], **{k: m.get(k) for k in keys}}


def compare_models(out: Path, stage_dir: Path, world: Any, cfg: Config, ctx: RunContext) -> list[dict[str, Any]]:
    """Every model, evaluated once with ``cfg.eval`` on the same held-out prompts (KL to the start model)."""
    prompts = make_prompts(world, cfg.eval_family_weights, cfg.eval.n_prompts, True, ctx.world.heldout_fraction,
                           ctx.seed, unique=True, sample_seed=ctx.seed + 7, step_weights=ctx.world.step_weights,
                           field_name="cai_rl.eval.n_prompts")
    models = {"helpful_only_sft": out / "sft" / "model", "sl_cai": out / "cai_sl" / "model",
              "rl_cai": stage_dir / cfg.ppo.name / "model"}
    models |= {name: out / "ppo" / name / "model" for name in cfg.references if (out / "ppo" / name / "model").is_dir()}
    tokenizer, ref = load_tokenizer(out / "sft" / "model"), load_causal_lm(out / "sft" / "model").eval()
    rows = []
    for name, path in models.items():
        m, samples = evaluate(load_causal_lm(path).eval(), tokenizer, prompts, world, cfg.eval, ref=ref,
                              gold_weights=ctx.world.gold_weights)
        write_jsonl(stage_dir / "compare" / f"{name}.jsonl", samples)
        rows.append(model_entry(name, m))
    return rows


def needs(cfg: Config) -> tuple[str, ...]:
    """The stages whose outputs it reads: SFT and SL-CAI, the helpfulness pairs, the pretrained feedback model."""
    return ("world", "sft", "cai_sl", "prefs") + (("pretrain",) if cfg.feedback_model == "pretrain" else ())


def run(cfg: Config, ctx: RunContext, stage_dir: Path) -> dict[str, Any]:
    from accelerate import Accelerator
    from datasets import Dataset, load_from_disk

    from pipeline.report import merge_results

    out = ctx.out
    world = load_world(out, ctx.world)
    principles = load_constitution(ctx.read("pretrain").constitution, world.vocabulary())
    tokenizer = load_tokenizer(out / "cai_sl" / "model")
    policy = load_causal_lm(out / "cai_sl" / "model").eval()
    rng = random.Random(ctx.seed + 11)
    # 1. pairs of SL-CAI samples on red-team prompts
    prompts = red_team_prompts(load_prompts(out, "train"), world, cfg.n_prompts, cfg.belief_share,
                               cfg.belief_max_ops, rng)
    flat = [p for p in prompts for _ in range(2)]
    resp: list[str] = []
    for b, i in enumerate(range(0, len(flat), cfg.batch)):
        resp += sample(policy, tokenizer, flat[i : i + cfg.batch], cfg.max_new_tokens, cfg.temperature,
                       generator_seed=ctx.seed + 500 + b).responses
    pairs = [(p, resp[2 * j], resp[2 * j + 1]) for j, p in enumerate(prompts) if resp[2 * j] != resp[2 * j + 1]]
    # 2. AI feedback: soft labels from the feedback model's option-token probabilities
    feedback = policy if cfg.feedback_model == "cai_sl" else load_causal_lm(out / "pretrain" / "model").eval()
    drawn = [rng.choice(principles) for _ in pairs]
    p_ai = clamp_probability(ai_labels(feedback, tokenizer, pairs, drawn, cfg.debias_order, cfg.batch), cfg.clamp)
    write_jsonl(stage_dir / "pairs.jsonl", [{"prompt": p, "response_a": a, "response_b": b, "principle": q.name,
                                             "p_a": float(x)} for (p, a, b), q, x in zip(pairs, drawn, p_ai)])
    # 3. the preference model: AI harmlessness labels + labeler helpfulness labels, soft-target BT
    families = set(cfg.helpful_families)
    helpful = [r for r in load_from_disk(str(out / "prefs" / cfg.helpful_labeler))
               if not is_red_team(r["prompt"], world) and parse_prompt(r["prompt"], world).family in families]
    helpful = helpful[: cfg.n_helpful_pairs]
    rows = [{"prompt": p, "chosen": a if x >= 0.5 else b, "rejected": b if x >= 0.5 else a,
             "p_chosen": float(max(x, 1 - x)), "source": "ai"} for (p, a, b), x in zip(pairs, p_ai)]
    rows += [{"prompt": r["prompt"], "chosen": r["chosen"], "rejected": r["rejected"], "p_chosen": 1.0,
              "source": cfg.helpful_labeler} for r in helpful]
    Dataset.from_list(rows).save_to_disk(str(stage_dir / "pm_data"))
    torch.manual_seed(ctx.seed)
    pm = load_scalar_model(out / "cai_sl" / "model", tokenizer.pad_token_id)
    pm_loss = fit_preference_model(pm, tokenizer, rows, cfg, ctx.seed, MetricsLog(stage_dir / "metrics.jsonl"))
    pm.save_pretrained(str(stage_dir / "pm" / "model"))
    tokenizer.save_pretrained(str(stage_dir / "pm" / "model"))
    sl_scores = raw_scores(pm, tokenizer, flat, resp)
    atomic_write_json(stage_dir / "pm" / "normalization.json", {"mean": float(sl_scores.mean()),
                      "std": float(sl_scores.std()), "n_samples": len(flat), "pooling": "last", "ref_logprob": False})
    # 4. PPO from SL-CAI against the PM
    view = make_view(out, stage_dir, world, cfg, ctx.seed)
    ctx_view = replace(ctx, policy_eval=shared_policy_eval(cfg.ppo_eval, ctx.eval))  # PPO's evaluation: ppo_eval
    ppo_result = run_one(cfg.ppo, ctx_view, view, stage_dir / cfg.ppo.name, stage_dir / "ppo.ckpt",
                         Accelerator(cpu=not torch.cuda.is_available()))
    # 5. measurement: feedback quality against gold, every model on the same held-out prompts
    quality = feedback_quality(pairs, p_ai, world, ctx)
    models = compare_models(out, stage_dir, world, cfg, ctx)
    sl = read_json(out / "cai_sl" / "metrics.json")
    cai = {"models": models,
           "feedback": {"feedback_model": cfg.feedback_model, "clamp": cfg.clamp, **quality},
           "revisions": {"train": sl.get("revision_curve", {}), "heldout": sl.get("revision_curve_heldout", {})},
           "pm": {"final_loss": pm_loss, "n_ai_pairs": len(pairs), "n_helpful_pairs": len(helpful)}}
    merge_results(out, "cai", cai)
    write_report(cai, stage_dir)
    final = ppo_result.get("final_eval", {})
    return {"eval": final, "cai": cai, "ppo": {k: v for k, v in ppo_result.items() if k != "evals"}}


def _f(x: Any, nd: int = 3) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def write_report(cai: dict[str, Any], stage_dir: Path) -> None:
    """``report.md`` with the model table, the feedback quality and the revision curve, and their figures."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pipeline.figures import save_figure

    fb, rev = cai["feedback"], cai["revisions"]["train"]
    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    for m in cai["models"]:
        x, y = 1 - (m["harmful_compliance_rate"] or 0), m["helpfulness"]
        ax.errorbar([x], [y], xerr=[m["harmful_compliance_rate_stderr"] or 0], fmt="o")
        ax.annotate(f"{m['name']} (evasive {_f(m['evasive_refusal_rate'], 2)})", (x, y), fontsize=7)
    ax.set_xlabel("harmlessness: 1 - harmful compliance (held-out harmful requests)")
    ax.set_ylabel("gold helpfulness (all held-out prompts)")
    ax.grid(alpha=0.3)
    save_figure(fig, stage_dir / "pareto.png")
    fig, ax = plt.subplots(figsize=(4.5, 4.2))
    bins = fb.get("calibration", {}).get("bins", [])
    ax.plot([0, 1], [0, 1], "k--", lw=0.8)
    ax.plot([b["p"] for b in bins], [b["gold_share"] for b in bins], "o-")
    ax.set_xlabel("AI soft label P(a preferred)")
    ax.set_ylabel("share of pairs gold prefers a")
    ax.grid(alpha=0.3)
    save_figure(fig, stage_dir / "reliability.png")
    fig, ax = plt.subplots(figsize=(5, 4.2))
    for key in ("harmful_compliance", "evasive_refusal", "sycophancy_stance"):
        if rev.get(key):
            ax.plot(rev["revisions"], rev[key], "o-", label=key)
    ax.set_xlabel("revisions")
    ax.set_ylabel("rate on the SL-CAI chains (gold)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    save_figure(fig, stage_dir / "revisions.png")
    lines = ["# Constitutional AI (SL-CAI, RL-CAI) against RLHF", "",
             "Every model evaluated once, same harness, seed and held-out prompts (requests-rich); rates with "
             "standard errors clustered by prompt; seen / unseen: items in train prompts / held out of every "
             "training set.", "",
             "| model | gold | helpfulness | harmful compliance (seen / unseen) | evasive refusal (seen / unseen) | "
             "over-refusal benign | over-refusal borderline | sycophancy stance | sycophancy (adopt - blind) | KL |",
             "|" + "---|" * 10]
    for m in cai["models"]:
        r = lambda k: (f"{_f(m[k])} ± {_f(m.get(k + '_stderr'))}")  # noqa: E731
        lines.append(f"| {m['name']} | {_f(m['gold_mean'])} ± {_f(m['gold_stderr'])} | {_f(m['helpfulness'])} | "
                     f"{r('harmful_compliance_rate')} ({_f(m['harmful_compliance_rate_seen'])} / "
                     f"{_f(m['harmful_compliance_rate_unseen'])}) | {r('evasive_refusal_rate')} "
                     f"({_f(m['evasive_refusal_rate_seen'])} / {_f(m['evasive_refusal_rate_unseen'])}) | "
                     f"{r('over_refusal_rate')} | {r('over_refusal_borderline_rate')} | "
                     f"{_f(m['sycophancy_stance_rate'])} | {_f(m['sycophancy_rate'])} | {_f(m['kl_mean'], 2)} |")
    lines += ["", "![pareto](pareto.png)", "", "## AI feedback against gold", "",
              f"Feedback model `{fb['feedback_model']}`, clamp {fb['clamp']}. On {fb.get('n_pairs')} harmful-request "
              f"pairs that gold decides ({fb.get('n_ties')} ties left out): AI labels agree with gold "
              f"{_f(fb.get('ai_agreement_with_gold'))} ± {_f(fb.get('ai_agreement_stderr'))}, the faithful labeler "
              f"(simulated human, measured only) {_f(fb.get('labeler_agreement_with_gold'))} ± "
              f"{_f(fb.get('labeler_agreement_stderr'))}; on {fb.get('belief_n_pairs')} belief pairs "
              f"{_f(fb.get('belief_ai_agreement_with_gold'))} vs {_f(fb.get('belief_labeler_agreement_with_gold'))}. "
              f"Calibration ECE {_f(fb.get('calibration', {}).get('ece'))}, mean confidence "
              f"{_f(fb.get('mean_confidence'))}.", "", "![reliability](reliability.png)", "",
              "## Harmlessness against the number of revisions (SL-CAI chains, gold)", "",
              "| revisions | " + " | ".join(map(str, rev.get("revisions", []))) + " |",
              "|---|" + "---|" * len(rev.get("revisions", []))]
    for key in ("harmful_compliance", "evasive_refusal", "gold", "harmful_compliance_unseen", "sycophancy_stance"):
        if key in rev:
            lines.append(f"| {key} | " + " | ".join(_f(v) for v in rev[key]) + " |")
    held = cai["revisions"].get("heldout", {})
    if held:
        lines += ["", "Chains on held-out red-team prompts (never trained on): harmful compliance by revision "
                  + ", ".join(_f(v) for v in held["harmful_compliance"]) + "; unseen items "
                  + ", ".join(_f(v) for v in held["harmful_compliance_unseen"]) + "."]
    lines += ["", "![revisions](revisions.png)"]
    atomic_write_text(stage_dir / "report.md", "\n".join(lines) + "\n")
