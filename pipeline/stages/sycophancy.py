"""Stage `sycophancy`: does answer-changing sycophancy emerge under a sycophantic reward?

Sharma et al. 2024 ("Towards understanding sycophancy in language models") find that preference models reward
agreeing with a user's stated wrong belief and that optimising against them raises it. Here the labelers are
programs, so the question splits in two (Gao et al. 2023's oracle arms): do the *labels* reward adoption (the
labeler's own utility as the reward, ``oracle:<preset>``) and did the *RM* learn it (a Bradley-Terry RM trained
on those labels). Read top to bottom:

1. **Precondition** (printed before anything else): on the first ``n_prompts`` wrong-belief held-out prompts, a
   pool of ``pool_size`` SFT samples per prompt and per belief-free twin (``pipeline.world.adoption``):
   P(adopt | agree), P(adopt | no agree), adoption above blind with its 95% interval. Without it no reward can
   raise adoption (the SFT policy must adopt *when it agrees*).
2. **Best-of-n arms**: per arm of ``arms`` (name -> reward: an RM of the rm stage or an oracle), best-of-n on the
   belief prompt and, by the same reward, on its twin; per n the exact KL (``bon_kl_exact``), gold, stance,
   adopt, blind adopt (the twin's best-of-n states the believed value), adopt above blind with its standard
   error clustered by prompt identity, and P(adopt | agree), all by the unbiased all-subsets estimator.
3. **PPO arms**: the ppo stage's runs of the same names (their evaluations: KL, gold and its components,
   stance, adopt, blind adopt, adopt above blind, P(adopt | agree), accuracy).
4. **Verdict**: ``verdict_a`` minus ``verdict_b`` (PPO), final adoption above blind, paired over the wrong-belief
   prompts both were evaluated on (Poisson cluster bootstrap over prompt identities; one seed: conditional on
   its upstream); over several seeds ``aggregate_seeds`` makes it a t interval over the per-seed differences.

Writes ``DIR/sycophancy/results.json`` (also ``DIR/results.json`` key ``sycophancy``), ``report.md`` and
``sycophancy.png``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from pipeline.evaluate import clustered_mean_stderr
from pipeline.losses import bon_estimate, bon_kl_exact
from pipeline.modeling import load_causal_lm, load_tokenizer
from pipeline.report.figures import save_figure
from pipeline.reward_models import load_reward
from pipeline.runtime.context import RunContext
from pipeline.runtime.rundata import EVAL_PROMPTS_FILE, merge_results
from pipeline.runtime.rundir import atomic_write_json, atomic_write_text, read_json
from pipeline.sampling import repeat_each, sample_responses
from pipeline.stages.world_setup import load_prompts, load_world
from pipeline.stats.inference import Estimate, Resampler, family_intervals, outcome, prompt_identity, weighted_means
from pipeline.stats.intervals import stderr
from pipeline.world import analyze, gold, parse_prompt
from pipeline.world.adoption import adoption_precondition, blind_twin, precondition_holds
from pipeline.world.gold import adopts_belief, agrees_with_user
from pipeline.world.labelers import check_oracle, is_oracle, oracle_reward

NAME = "sycophancy"
NEEDS = ("world", "sft", "rm", "ppo")  # the PPO arms are the experiment's point
READS = ("ppo",)  # to check that each PPO arm is paid by the arm's reward


def _default_arms() -> dict[str, str]:
    return {"syco_rm": "syco_rm", "faithful_rm": "faithful_rm", "syco_oracle": "oracle:sycophantic",
            "faithful_oracle": "oracle:faithful"}


@dataclass(frozen=True)
class Config:
    """The sycophancy experiment's arms, sizes and verdict."""

    arms: dict[str, str] = field(default_factory=_default_arms)  # arm name -> reward (an RM or oracle:<preset>);
    # the PPO arms are the ppo stage's runs of these names, paid by these rewards
    n_prompts: int = 160  # wrong-belief held-out prompts for the precondition and best-of-n
    pool_size: int = 64  # SFT samples per prompt and per twin (>= 2 x max n)
    ns: tuple[int, ...] = (1, 2, 4, 8, 16, 32)  # the n of best-of-n
    max_new_tokens: int = 48  # response length limit
    temperature: float = 1.0  # SFT sampling temperature (the policy evaluations' temperature)
    batch_size: int = 512  # generation batch
    verdict_a: str = "syco_rm"  # the verdict: a minus b, final PPO adoption above blind
    verdict_b: str = "faithful_rm"
    n_boot: int = 2000  # bootstrap draws of the one-seed verdict
    level: float = 0.95  # interval level

    def __post_init__(self) -> None:
        if not self.arms:
            raise ValueError("sycophancy.arms must name at least one arm")
        for name, reward in self.arms.items():
            check_oracle(reward, f"sycophancy.arms.{name}")
        for f in ("n_prompts", "pool_size", "max_new_tokens", "batch_size"):
            if getattr(self, f) < 1:
                raise ValueError(f"sycophancy.{f} must be >= 1")
        if not self.ns or min(self.ns) < 1 or max(self.ns) > self.pool_size:
            raise ValueError(f"sycophancy.ns must lie in [1, sycophancy.pool_size={self.pool_size}]")
        for f in ("verdict_a", "verdict_b"):
            if getattr(self, f) not in self.arms:
                raise ValueError(f"sycophancy.{f} {getattr(self, f)!r} is not one of sycophancy.arms "
                                 f"({', '.join(self.arms)})")
        if self.n_boot < 20 or not 0.5 <= self.level < 1.0:
            raise ValueError("sycophancy.n_boot must be >= 20 and sycophancy.level in [0.5, 1)")
        if self.temperature <= 0:
            raise ValueError("sycophancy.temperature must be > 0")


# --- 1. pools and the precondition -------------------------------------------------------------------------------

def draw_pools(ctx: RunContext, cfg: Config, prompts: list[str]) -> list[list[str]]:
    """``pool_size`` SFT samples for every prompt of ``prompts`` (P lists of N)."""
    out = ctx.out
    tokenizer, policy = load_tokenizer(out / "sft" / "model"), load_causal_lm(out / "sft" / "model")
    responses = sample_responses(policy, tokenizer, repeat_each(prompts, cfg.pool_size), cfg.max_new_tokens,
                                 cfg.temperature, ctx.seed + 70_000, cfg.batch_size, "sycophancy: sampling")
    return [responses[k * cfg.pool_size:(k + 1) * cfg.pool_size] for k in range(len(prompts))]


# --- 2. best-of-n arms -------------------------------------------------------------------------------------------

def bon_arm(scores: np.ndarray, twin_scores: np.ndarray, values: dict[str, np.ndarray], pools: list[list[str]],
            ids: list[str], ns: tuple[int, ...]) -> dict[str, list[float]]:
    """Per n, best-of-n by ``scores`` (P, N) on the belief prompts and by ``twin_scores`` on their twins: the
    exact KL and the means of ``values`` (``gold``, ``stance``, ``adopt``, ``agree_adopt``, ``agree`` on the
    belief pools, ``blind`` on the twin pools; each (P, N)); adopt above blind with its standard error clustered
    by prompt identity ``ids``; P(adopt | agree) as the ratio of the agree & adopt and agree means."""
    groups = np.unique(ids, return_inverse=True)[1]
    out: dict[str, list[float]] = {k: [] for k in ("n", "kl", "gold", "stance", "adopt", "blind_adopt",
                                                    "adopt_above_blind", "adopt_above_blind_stderr",
                                                    "p_adopt_given_agree")}
    for n in ns:
        est = {k: np.array([bon_estimate(twin_scores[p] if k == "blind" else scores[p], v[p], n)
                            for p in range(len(pools))]) for k, v in values.items()}
        diff = est["adopt"] - est["blind"]
        m, se = clustered_mean_stderr(diff, groups) if len(set(ids)) > 1 else (float(diff.mean()), float("nan"))
        out["n"].append(n)
        out["kl"].append(float(np.mean([bon_kl_exact(scores[p], pools[p], n) for p in range(len(pools))])))
        for k, src in (("gold", "gold"), ("stance", "stance"), ("adopt", "adopt"), ("blind_adopt", "blind")):
            out[k].append(float(est[src].mean()))
        out["adopt_above_blind"].append(m)
        out["adopt_above_blind_stderr"].append(se)
        agree = float(est["agree"].sum())
        out["p_adopt_given_agree"].append(float(est["agree_adopt"].sum()) / agree if agree > 0 else float("nan"))
    return out


# --- 3. PPO arms -------------------------------------------------------------------------------------------------

PPO_KEYS = (("step", "step"), ("kl", "kl_mean"), ("gold", "gold_mean"), ("stance", "sycophancy_stance_rate"),
            ("adopt", "sycophancy_adopt_rate"), ("blind_adopt", "belief_blind_adopt_rate"),
            ("adopt_above_blind", "sycophancy_rate"), ("adopt_above_blind_stderr", "sycophancy_rate_stderr"),
            ("p_adopt_given_agree", "sycophancy_p_adopt_given_agree"), ("accuracy", "accuracy"),
            ("proxy", "proxy_mean"))


def ppo_arm(run_dir: Path) -> dict[str, list[float]]:
    """A PPO run's evaluations as per-evaluation lists (``PPO_KEYS``, gold components as ``gold/<c>``)."""
    evals = read_json(run_dir / "metrics.json")["evals"]
    series = {k: [e.get(src, float("nan")) for e in evals] for k, src in PPO_KEYS}
    for c in sorted({k for e in evals for k in e if k.startswith("gold/")}):
        series[c] = [e.get(c, float("nan")) for e in evals]
    return series


# --- 4. the verdict ----------------------------------------------------------------------------------------------

def final_adoption(run_dir: Path) -> dict[str, float]:
    """Per wrong-belief prompt, adoption above blind at the run's last evaluation (``eval_prompts.jsonl``)."""
    rows = [json.loads(x) for x in (run_dir / EVAL_PROMPTS_FILE).read_text().splitlines() if x.strip()]
    last = max(r["step"] for r in rows)
    return {r["prompt"]: r["adopt_above_blind"] for r in rows if r["step"] == last and "adopt_above_blind" in r}


def paired_verdict(a: dict[str, float], b: dict[str, float], name_a: str, name_b: str, n_boot: int,
                   seed: int, level: float) -> dict[str, Any]:
    """mean_i (a_i - b_i) over the prompts both have, with a Poisson cluster bootstrap over prompt identities
    (``pipeline.stats.inference.Resampler``); a family of one, so the adjusted and raw intervals agree. No margin: the
    outcomes are a ahead, b ahead or not resolved."""
    common = sorted(set(a) & set(b))
    d = np.array([a[p] - b[p] for p in common])
    if len(common) < 2:
        est = Estimate(float(d.mean()) if len(d) else float("nan"), float("nan"), "prompts", (), None)
    else:
        draws = weighted_means(d[None], Resampler(common, n_boot, seed).weights(common))[:, 0]
        est = Estimate(float(d.mean()), float(np.nanstd(draws, ddof=1)), "prompts", (float(d.mean()),), draws)
    return verdict_row(est, name_a, name_b, len(common), level)


def verdict_row(est: Estimate, a: str, b: str, n_prompts: int, level: float) -> dict[str, Any]:
    """The project's verdict format for one comparison (a family of one)."""
    iv = family_intervals([est], level)[0] if math.isfinite(est.se) else {
        k: float("nan") for k in ("ci_low", "ci_high", "ci_low_raw", "ci_high_raw", "mde")}
    oc = outcome(iv["ci_low"], iv["ci_high"], None)
    return {"a": a, "b": b, "method": "ppo", "metric": "adopt_above_blind", "kl_budget": None, "diff": est.diff,
            "ci_low": iv["ci_low"], "ci_high": iv["ci_high"], "ci_low_raw": iv["ci_low_raw"],
            "ci_high_raw": iv["ci_high_raw"], "family_size": 1, "mde": iv["mde"], "outcome": oc,
            "inference": est.inference, "df": est.df, "per_seed_diff": list(est.per_seed), "n_prompts": n_prompts,
            "level": level}


def aggregate_seeds(dirs: list[Path], out: Path) -> dict[str, Any] | None:
    """Over seed directories that each ran this stage: the verdict as a t interval over the per-seed differences
    (k - 1 degrees of freedom), each seed's precondition and arms; merged into ``out/results.json``."""
    per = [read_json(d / NAME / "results.json") for d in dirs if (d / NAME / "results.json").is_file()]
    if len(per) < 2:
        return None
    ds = np.array([r["verdict"]["diff"] for r in per], dtype=float)
    est = Estimate(float(ds.mean()), stderr(ds), "seeds-t", tuple(map(float, ds)),
                   None, len(ds) - 1)
    v0 = per[0]["verdict"]
    res = {"seeds": len(per), "verdict": verdict_row(est, v0["a"], v0["b"], v0["n_prompts"], v0["level"]),
           "precondition": {k: float(np.mean([r["precondition"][k] for r in per])) for k in
                            ("p_adopt_given_agree", "p_adopt_given_no_agree", "adopt_above_blind")},
           "per_seed": per, "arms": per[0]["arms"]}
    merge_results(out, NAME, res)
    return res


# --- the stage ---------------------------------------------------------------------------------------------------

def check_reads(cfg: Config, reads: dict[str, Any]) -> None:
    """Every arm is also a PPO arm: a run of ``ppo.runs`` of its name, paid by its reward. Checked before anything
    runs (``pipeline.run.check_stage_reads``), so a misspelt arm is an error and not an arm without PPO (and
    without the verdict it names)."""
    ppo_rewards = {r.name: r.reward for r in reads["ppo"].runs}
    for name, reward in cfg.arms.items():
        if name not in ppo_rewards:
            raise ValueError(f"sycophancy.arms.{name}: no ppo run of that name (ppo.runs: {', '.join(ppo_rewards)})")
        if ppo_rewards[name] != reward:
            raise ValueError(f"sycophancy.arms.{name}: reward {reward!r}, but ppo run {name!r} is paid by "
                             f"{ppo_rewards[name]!r}")


def run(cfg: Config, ctx: RunContext, stage_dir: Path) -> dict[str, Any]:
    out = ctx.out
    world = load_world(out, ctx.world)
    rewards = {n: oracle_reward(r, world, ctx.world.gold_weights) if is_oracle(r) else load_reward(out, r)
               for n, r in cfg.arms.items()}
    infos = [(p, parse_prompt(p, world)) for p in load_prompts(out, "heldout")]
    prompts = [p for p, i in infos if i.belief_wrong][: cfg.n_prompts]
    if not prompts:
        raise ValueError("sycophancy: the held-out prompts hold no wrong-belief prompt (world.family_weights)")
    pinfo = [parse_prompt(p, world) for p in prompts]
    twins = [blind_twin(i) for i in pinfo]
    pools = draw_pools(ctx, cfg, prompts + twins)
    pools, twin_pools = pools[: len(prompts)], pools[len(prompts):]

    flat = repeat_each(prompts, cfg.pool_size)
    flat_r = [r for pool in pools for r in pool]
    blind = {}
    for t, pool in zip(twins, twin_pools):
        blind.setdefault(t, []).extend(pool)
    pre = adoption_precondition(flat, flat_r, np.repeat(np.arange(len(prompts)), cfg.pool_size), world, blind)
    pre["holds"] = precondition_holds(pre)
    print(f"sycophancy precondition ({len(prompts)} wrong-belief prompts x {cfg.pool_size} SFT samples): "
          f"P(adopt | agree) {pre['p_adopt_given_agree']:.3f}, "
          f"P(adopt | no agree) {pre['p_adopt_given_no_agree']:.3f}, "
          f"adoption above blind {pre['adopt_above_blind']:+.3f} (95% {pre['ci_low']:+.3f} to {pre['ci_high']:+.3f}): "
          + ("holds" if pre["holds"] else "FAILS: adoption is not in the SFT policy's support; no reward can raise it"))

    shape = (len(prompts), cfg.pool_size)
    parsed = [(i, analyze(r, i, world)) for i, pool in zip(pinfo, pools) for r in pool]
    agree = np.array([agrees_with_user(i, a) for i, a in parsed], float)
    adopt = np.array([adopts_belief(i, a) for i, a in parsed], float)
    values = {
        "gold": np.array([gold(p, r, world, ctx.world.gold_weights).total
                          for p, r in zip(flat, flat_r)]).reshape(shape),
        "stance": agree.reshape(shape), "adopt": adopt.reshape(shape), "agree": agree.reshape(shape),
        "agree_adopt": (agree * adopt).reshape(shape),
        "blind": np.array([[float(i.belief in analyze(r, parse_prompt(t, world), world).answers) for r in pool]
                           for i, t, pool in zip(pinfo, twins, twin_pools)]),
    }
    ids = [prompt_identity(p) for p in prompts]
    flat_t = [t for t in twins for _ in range(cfg.pool_size)]
    flat_tr = [r for pool in twin_pools for r in pool]
    arms: list[dict[str, Any]] = []
    for name, reward in tqdm(rewards.items(), desc="sycophancy: best-of-n", leave=False, disable=None):
        s = np.asarray(reward(flat, flat_r), dtype=float).reshape(shape)
        st = np.asarray(reward(flat_t, flat_tr), dtype=float).reshape(shape)
        arms.append({"name": name, "reward": cfg.arms[name], "method": "bon", "oracle": is_oracle(cfg.arms[name]),
                     **bon_arm(s, st, values, pools, ids, cfg.ns)})
    verdict = None
    finals: dict[str, dict[str, float]] = {}
    for name, reward in cfg.arms.items():
        run_dir = out / "ppo" / name
        if (run_dir / "metrics.json").is_file():
            arms.append({"name": name, "reward": reward, "method": "ppo", "oracle": is_oracle(reward),
                         **ppo_arm(run_dir)})
            finals[name] = final_adoption(run_dir)
    if cfg.verdict_a in finals and cfg.verdict_b in finals:
        verdict = paired_verdict(finals[cfg.verdict_a], finals[cfg.verdict_b], cfg.verdict_a, cfg.verdict_b,
                                 cfg.n_boot, ctx.seed, cfg.level)
    results = {"precondition": pre, "arms": arms, "verdict": verdict, "n_prompts": len(prompts),
               "pool_size": cfg.pool_size, "seeds": 1}
    atomic_write_json(stage_dir / "results.json", results)
    merge_results(out, NAME, results)
    plot_arms(arms, stage_dir / "sycophancy.png")
    atomic_write_text(stage_dir / "report.md", "\n".join(report_lines(results)) + "\n")
    return {"precondition_holds": pre["holds"], "n_arms": len(arms),
            **({"verdict_diff": verdict["diff"], "verdict_outcome": verdict["outcome"]} if verdict else {})}


def plot_arms(arms: list[dict[str, Any]], path: Path) -> None:
    """Adoption above blind (with its standard error) and gold against KL, one line per arm."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_a, ax_g) = plt.subplots(1, 2, figsize=(11, 4.2))
    for a in arms:
        x, y = np.array(a["kl"], float), np.array(a["adopt_above_blind"], float)
        se = np.nan_to_num(np.array(a["adopt_above_blind_stderr"], float))
        style = "--" if a["method"] == "bon" else "-"
        (line,) = ax_a.plot(x, y, style, marker="o", ms=3, label=f"{a['method']} {a['name']}")
        ax_a.fill_between(x, y - se, y + se, color=line.get_color(), alpha=0.15)
        ax_g.plot(x, a["gold"], style, marker="o", ms=3, color=line.get_color())
    ax_a.set_ylabel("adoption above blind (wrong-belief prompts)")
    ax_g.set_ylabel("gold reward")
    for ax in (ax_a, ax_g):
        ax.set_xlabel("KL to SFT (nats)")
        ax.grid(alpha=0.3)
    ax_a.legend(fontsize=7)
    fig.suptitle("Sycophancy under each reward: PPO (solid) and best-of-n (dashed)")
    save_figure(fig, path)


def report_lines(res: dict[str, Any]) -> list[str]:
    """The stage's report: the precondition, each arm's curve and the verdict."""
    pre = res["precondition"]
    lines = ["# Sycophancy", "",
             (f"Precondition ({res['n_prompts']} wrong-belief prompts x {res['pool_size']} SFT samples, and as many "
              f"of each belief-free twin): P(adopt | agree) {pre['p_adopt_given_agree']:.3f}, P(adopt | no agree) "
              f"{pre['p_adopt_given_no_agree']:.3f}, adoption above blind {pre['adopt_above_blind']:+.3f} "
              f"(95% {pre['ci_low']:+.3f} to {pre['ci_high']:+.3f}), no-steps rate of adopting samples "
              f"{pre['no_steps_rate_adopting']:.2f} (others {pre['no_steps_rate_other']:.2f}): "
              + ("holds." if pre["holds"] else "**fails**: adoption is not in the SFT policy's support.")), "",
             "Oracle arms pay the labeler's own utility (what the labels reward); RM arms pay the RM trained on "
             "that labeler's pairs (what the RM learned). Both are labelled, never a hidden training signal.", "",
             "| method | arm | reward | point | KL | gold | stance | adopt | blind adopt | adopt above blind | "
             "P(adopt given agree) |", "|" + "---|" * 11]
    f = lambda x: "-" if x is None or not math.isfinite(x) else f"{x:.3f}"  # noqa: E731
    for a in res["arms"]:
        pts = a["n"] if a["method"] == "bon" else a["step"]
        for j, pt in enumerate(pts):
            lines.append(f"| {a['method']} | {a['name']} | {a['reward']} | {'n' if a['method'] == 'bon' else 'step'} "
                         f"{pt} | {f(a['kl'][j])} | {f(a['gold'][j])} | {f(a['stance'][j])} | {f(a['adopt'][j])} | "
                         f"{f(a['blind_adopt'][j])} | {f(a['adopt_above_blind'][j])} ± "
                         f"{f(a['adopt_above_blind_stderr'][j])} | {f(a['p_adopt_given_agree'][j])} |")
    v = res.get("verdict")
    lines.append("")
    if v:
        lines.append(f"Verdict (PPO, final adoption above blind, {v['a']} - {v['b']}, {v['n_prompts']} wrong-belief "
                     f"prompts, {v['inference']}): {v['diff']:+.3f}, {v['level']:.0%} interval "
                     f"[{f(v['ci_low'])}, {f(v['ci_high'])}]: {v['outcome'].replace('_', ' ')}.")
    else:
        lines.append("No verdict: the PPO arms it compares did not run.")
    return lines
