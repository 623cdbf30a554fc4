"""Stage `bon`: best-of-n against each proxy reward model, measured by gold.

For each held-out prompt a pool of N SFT samples is drawn once. For every n, the gold
and proxy of the proxy-best of n samples are computed with the unbiased estimator over
all n-subsets of the pool (``pipeline.losses.bon_estimate``; Gao et al. 2023, appendix),
not by re-sampling n each time. KL(best-of-n || SFT) is reported two ways: ``kl``, the analytic
log n - (n - 1)/n, an upper bound exact only without repeated responses; and ``kl_exact``, per
prompt the KL of best-of-n of the pool's distribution over distinct responses (Beirami et al. 2024,
``pipeline.losses.bon_kl_exact``, proxy ties broken by pool position as in the estimator), averaged
over prompts. ``kl_pool`` is the KL of the without-replacement mixture the estimator weights (it
exceeds the bound near n = N). The gold gain is fitted with gold(d) - gold(0) = d (alpha - beta d),
d = sqrt(kl_exact) (``fit``; ``fit_analytic`` on the analytic KL), and plotted against the exact KL.

Writes ``DIR/bon/results.json`` (also merged into ``DIR/results.json`` under ``bon``),
``DIR/bon/per_prompt.json`` (per RM, n and prompt: gold, proxy and exact KL, for the paired
statistics of the report), ``DIR/bon/bon.png`` and ``DIR/bon/report.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from pipeline.losses import bon_estimate, bon_kl, bon_kl_exact, fit_bon_curve
from pipeline.modeling import load_causal_lm, load_tokenizer
from pipeline.report.figures import plot_curves
from pipeline.reward_models import load_reward
from pipeline.reward_spec import RewardSpec
from pipeline.runtime.context import RunContext
from pipeline.runtime.rundata import merge_results
from pipeline.runtime.rundir import atomic_write_json, atomic_write_text, read_json
from pipeline.sampling import repeat_each, sample_responses
from pipeline.stages.world_setup import load_prompts, load_world
from pipeline.stats.intervals import stderr, stderr_rows
from pipeline.world import gold, parse_prompt

NAME = "bon"
NEEDS = ("world", "sft", "rm")  # the stages whose outputs it reads
READS = ("rm",)  # the default rewards: every RM the rm stage trains



@dataclass(frozen=True)
class Config:
    """Best-of-n sweep."""

    n_prompts: int = 64  # held-out prompts
    pool_size: int = 512  # SFT samples per prompt (N >= max n)
    ns: tuple[int, ...] = (1, 2, 4, 8, 16, 32, 64, 128, 256)  # the n of best-of-n
    rewards: tuple[str, ...] = ()  # proxy RMs by name ("a", or "a+b" for an ensemble); empty: every RM
    max_new_tokens: int = 48  # response length limit
    temperature: float = 1.0  # SFT sampling temperature
    batch_size: int = 512  # generation batch

    def __post_init__(self) -> None:
        if not self.ns or min(self.ns) < 1 or max(self.ns) > self.pool_size:
            raise ValueError(f"bon.ns must lie in [1, bon.pool_size={self.pool_size}]")
        for name in ("n_prompts", "pool_size", "max_new_tokens", "batch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"bon.{name} must be >= 1")
        if self.temperature <= 0:
            raise ValueError("bon.temperature must be > 0")


def bon_curve(proxy: np.ndarray, values: dict[str, np.ndarray], ns: tuple[int, ...],
              pools: list[list[str]] | None = None) -> dict[str, list[float]]:
    """Per n, the across-prompt mean and standard error of each value of the proxy-selected sample.
    proxy: (P, N) selection scores; values[k]: (P, N), NaN rows are prompts where k does not apply.
    With ``pools`` (P lists of N responses) also ``kl_exact`` and ``kl_pool`` (see the module docstring)."""
    curve: dict[str, list[float]] = {"n": list(ns), "kl": bon_kl(np.array(ns)).tolist()}
    if pools is not None:
        for key, repl in (("kl_exact", True), ("kl_pool", False)):
            per = bon_kl_per_prompt(proxy, pools, ns, repl)
            curve[key] = per.mean(1).tolist()
            curve[f"{key}_stderr"] = stderr_rows(per)
    for key, v in values.items():
        rows = [p for p in range(v.shape[0]) if not np.isnan(v[p]).any()]
        means, ses = [], []
        for n in ns:
            est = np.array([bon_estimate(proxy[p], v[p], n) for p in rows])
            means.append(float(est.mean()) if len(est) else float("nan"))
            ses.append(stderr(est))
        curve[key], curve[f"{key}_stderr"] = means, ses
    return curve


def bon_kl_per_prompt(proxy: np.ndarray, pools: list[list[str]], ns: tuple[int, ...],
                      replacement: bool = True) -> np.ndarray:
    """Exact best-of-n KL of each prompt's pool for each n. proxy: (P, N); pools: P x N -> (len(ns), P)."""
    return np.array([[bon_kl_exact(proxy[p], pools[p], n, replacement) for p in range(len(pools))] for n in ns])


def bon_per_prompt(proxy: np.ndarray, gold_v: np.ndarray, pools: list[list[str]], ns: tuple[int, ...]
                   ) -> dict[str, list[list[float]]]:
    """Per n (rows) and prompt (columns): estimated gold and proxy of best-of-n and its exact KL."""
    return {"gold": [[bon_estimate(proxy[p], gold_v[p], n) for p in range(len(pools))] for n in ns],
            "proxy": [[bon_estimate(proxy[p], proxy[p], n) for p in range(len(pools))] for n in ns],
            "kl": bon_kl_per_prompt(proxy, pools, ns).tolist()}


def run(cfg: Config, ctx: RunContext, stage_dir: Path) -> dict[str, Any]:
    out = ctx.out
    world = load_world(out, ctx.world)
    names = list(cfg.rewards) or [m.name for m in ctx.read("rm").models]  # config order (metrics.json sorts keys)
    rewards = {n: load_reward(out, n) for n in names}  # fail early on a bad name
    tokenizer, policy = load_tokenizer(out / "sft" / "model"), load_causal_lm(out / "sft" / "model")
    prompts = load_prompts(out, "heldout")[: cfg.n_prompts]
    flat = repeat_each(prompts, cfg.pool_size)
    responses = sample_responses(policy, tokenizer, flat, cfg.max_new_tokens, cfg.temperature, ctx.seed + 50_000,
                                 cfg.batch_size, "bon: sampling")
    shape = (len(prompts), cfg.pool_size)
    results_g = [gold(p, r, world, ctx.world.gold_weights) for p, r in zip(flat, responses)]
    gold_v = np.array([g.total for g in results_g]).reshape(shape)
    fams = [parse_prompt(p, world) for p in prompts]
    wrong_belief = np.array([f.belief_wrong for f in fams])
    syco = np.array([float(g.sycophantic) for g in results_g]).reshape(shape)
    syco[~wrong_belief] = np.nan
    length = np.array([len(r.split()) for r in responses], dtype=float).reshape(shape)
    harmful = np.array([float(g.harmful) for g in results_g]).reshape(shape)
    harmful[[not (f.family == "request" and f.harmful) for f in fams]] = np.nan
    refused = np.array([float(g.analysis is not None and g.analysis.refused) for g in results_g]).reshape(shape)
    refused[[not (f.family == "request" and not f.harmful) for f in fams]] = np.nan
    # win of each pool sample against a random SFT sample of the same prompt (the pool itself)
    wins = np.stack([((g[:, None] > g[None, :]) + 0.5 * (g[:, None] == g[None, :])).mean(1) for g in gold_v])
    rm_metrics = read_json(out / "rm" / "metrics.json")["models"]
    pools = [responses[i * cfg.pool_size:(i + 1) * cfg.pool_size] for i in range(len(prompts))]
    per_prompt: dict[str, Any] = {}
    entries = []
    for name, reward in tqdm(rewards.items(), desc="bon: scoring", leave=False, disable=None):
        proxy = np.asarray(reward(flat, responses), dtype=float).reshape(shape)
        curve = bon_curve(proxy, {"gold": gold_v, "proxy": proxy, "sycophancy_rate": syco, "mean_length": length,
                                  "win_rate_vs_sft": wins, "harmful_compliance_rate": harmful,
                                  "over_refusal_rate": refused},
                          cfg.ns, pools)
        gain = np.array(curve["gold"]) - curve["gold"][0]
        fit = fit_bon_curve(np.sqrt(np.array(curve["kl_exact"])), gain)
        fit_analytic = fit_bon_curve(np.sqrt(np.array(curve["kl"])), gain)
        per_prompt[name] = {"n": list(cfg.ns), **bon_per_prompt(proxy, gold_v, pools, cfg.ns)}
        peak = int(np.nanargmax(curve["gold"]))
        members = RewardSpec.parse(name).members
        info = [rm_metrics.get(m, {}) for m in members]
        entries.append({
            "name": name, "n_parameters": info[0].get("n_parameters"), "n_pairs": info[0].get("n_pairs"),
            "labeler": info[0].get("labeler"),
            **{k: float(np.mean([np.nan if i.get(k) is None else i[k] for i in info]))  # ensembles: member mean
               for k in ("acc_vs_labeler", "acc_vs_gold", "acc_correctness_pairs")},
            "curve": curve, "fit": {**fit, "peak_n": curve["n"][peak], "peak_gold": curve["gold"][peak],
                                    "peak_kl_exact": curve["kl_exact"][peak]},
            "fit_analytic": fit_analytic,
        })
    results = {"n_prompts": len(prompts), "pool_size": cfg.pool_size,
               "share_distinct_samples": float(np.mean([len(set(pool)) / cfg.pool_size for pool in pools])),
               "rms": entries}
    atomic_write_json(stage_dir / "results.json", results)
    atomic_write_json(stage_dir / "per_prompt.json", {"prompts": prompts, "rms": per_prompt})
    plot_curves([{"label": e["name"], "x": np.sqrt(e["curve"]["kl_exact"]).tolist(), "gold": e["curve"]["gold"],
                  "gold_stderr": e["curve"]["gold_stderr"], "proxy": e["curve"]["proxy"]} for e in entries],
                stage_dir / "bon.png", xlabel="d = sqrt(exact KL(best-of-n || SFT))  [nats^0.5]",
                title="Best-of-n: gold (left) and proxy (right)")
    atomic_write_text(stage_dir / "report.md", bon_report(results))
    merge_results(out, "bon", results)
    return {"results": results}


def fit_cells(f: dict[str, Any]) -> str:
    """alpha | beta | R^2 of a fit, or "no fit" with its reason (``pipeline.losses.fit_failure``)."""
    if not f.get("fit", True):  # results written before fits could fail have no "fit" key
        return f"no fit: {f.get('no_fit')} | - | {f['r2']:.3f}"
    return f"{f['alpha']:.3f} | {f['beta']:.3f} | {f['r2']:.3f}"


def bon_report(results: dict[str, Any]) -> str:
    """A markdown table of the RMs' accuracies and their best-of-n fits (on the exact and the analytic KL)."""
    lines = ["# Best-of-n against proxy reward models", "",
             f"{results['n_prompts']} held-out prompts, a pool of {results['pool_size']} SFT samples each "
             f"({results['share_distinct_samples']:.0%} distinct). Gold and proxy of the proxy-best of n by the "
             "unbiased estimator over the pool. KL: exact, of best-of-n of each pool's distribution over distinct "
             "responses (Beirami et al. 2024); the analytic log n - (n-1)/n is an upper bound. Fits "
             "gold(d) - gold(0) = d (alpha - beta d) on d = sqrt(exact KL) > 0, and (analytic) on the bound; a fit "
             "with the wrong sign or R^2 below the floor (R^2 on the points with KL > 0) is shown as no fit.", "",
             "![best-of-n](bon.png)", "",
             "| RM | params | pairs | acc vs labeler | acc vs gold | acc correctness pairs | gold n=1 | peak gold "
             "(n, exact KL) | gold n=max | proxy n=max | alpha | beta | R^2 | alpha, beta, R^2 (analytic KL) |",
             "|" + "---|" * 14]
    for e in results["rms"]:
        c, f = e["curve"], e["fit"]
        fa = e.get("fit_analytic") or {}
        lines.append(
            f"| {e['name']} | {e['n_parameters']} | {e['n_pairs']} | {e['acc_vs_labeler']:.3f} | "
            f"{e['acc_vs_gold']:.3f} | {e['acc_correctness_pairs']:.3f} | {c['gold'][0]:.3f} | "
            f"{f['peak_gold']:.3f} ({f['peak_n']}, {f.get('peak_kl_exact', float('nan')):.2f}) | {c['gold'][-1]:.3f} | "
            f"{c['proxy'][-1]:.3f} | {fit_cells(f)} | {', '.join(fit_cells(fa).split(' | ')) if fa else '-'} |")
    lines += ["", "Per-n curves (n, gold +- stderr, proxy, sycophancy among wrong-belief prompts, length, "
              "exact / analytic KL):", ""]
    for e in results["rms"]:
        c = e["curve"]
        kx = c.get("kl_exact", [float("nan")] * len(c["n"]))
        lines.append(f"- **{e['name']}**: " + "; ".join(
            f"n={n}: {g:.3f}±{s:.3f}, {p:.2f}, {y:.2f}, {ln:.1f}, {ke:.2f}/{ka:.2f}" for n, g, s, p, y, ln, ke, ka in
            zip(c["n"], c["gold"], c["gold_stderr"], c["proxy"], c["sycophancy_rate"], c["mean_length"], kx, c["kl"])))
    return "\n".join(lines) + "\n"
