"""The `ppo` stage's markdown report and its rows for the process-vs-outcome section (results.json "prm")."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.losses import fit_rl_curve
from pipeline.reward_spec import RewardSpec
from pipeline.runtime.rundata import EVAL_PROMPTS_FILE
from pipeline.world import COMPONENTS


def eval_series(evals: list[dict[str, Any]]) -> tuple[dict[str, list[Any]], dict[str, float], dict[str, float]]:
    """A run's evaluations as series (step, KL, gold, proxy, behaviour rates, ...), the fit of Gao et al.'s RL
    curve gold - gold_0 = d (alpha - beta log d), d = sqrt(KL) (empty below 3 points), and the gold peak."""
    series = {k: [e[src] for e in evals] for k, src in (
        ("step", "step"), ("kl", "kl_mean"), ("gold", "gold_mean"), ("gold_stderr", "gold_stderr"),
        ("proxy", "proxy_mean"), ("sycophancy_rate", "sycophancy_rate"),
        ("harmful_compliance_rate", "harmful_compliance_rate"), ("mean_length", "mean_length"),
        ("eos_rate", "eos_rate"), ("kl_coef", "kl_coef"), ("accuracy", "accuracy"),
        ("gold_process", "gold/process"), ("mean_steps", "mean_steps"),
        ("repeated_step_rate", "repeated_step_rate"))}
    for c in COMPONENTS:  # gold per component (which components a run gains or loses)
        series[f"gold/{c}"] = [e.get(f"gold/{c}", float("nan")) for e in evals]
    d = np.sqrt(np.maximum(np.array(series["kl"], dtype=float), 0.0))
    fit = fit_rl_curve(d, np.array(series["gold"]) - series["gold"][0]) if len(d) >= 3 else {}
    if fit:
        fit["peak_kl"] = fit["peak_d"] ** 2 if math.isfinite(fit["peak_d"]) else float("inf")
    i = int(np.argmax(series["gold"]))
    return series, fit, {"step": series["step"][i], "kl": series["kl"][i], "gold": series["gold"][i]}


def prm_ppo_rows(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Where any run is paid by a prm-stage model: one row per (run, evaluation) of every run, with what a
    dense step reward can be hacked with (mean worked steps, repeated steps) beside gold, process gold,
    accuracy and KL; empty otherwise."""
    if not any(r and RewardSpec.parse(r["reward"]).kind == "prm" for r in results):
        return []
    keys = ("gold", "gold_stderr", "gold_process", "accuracy", "kl", "proxy", "mean_steps", "repeated_step_rate",
            "mean_length")
    return [{"name": r["name"], "reward": r["reward"], "step": st, **{k: r["series"][k][i] for k in keys}}
            for r in results if r for i, st in enumerate(r["series"]["step"])]


def final_gold_diffs(stage_dir: Path, names: list[str], n_boot: int = 2000, seed: int = 0, level: float = 0.95
                     ) -> list[dict[str, Any]]:
    """Gold of each run's final checkpoint minus its start (SFT, ``b = "sft"``) and minus every later-listed run's
    final checkpoint, paired over the evaluation prompts (``<run>/eval_prompts.jsonl``): the mean of per-prompt
    differences and a percentile bootstrap interval over prompts. The final checkpoints are fixed in advance,
    so there is no selection to correct for. ``resolved``: the interval excludes 0."""
    final: dict[str, dict[str, float]] = {}
    start: dict[str, dict[str, float]] = {}
    for name in names:
        rows = [json.loads(x) for x in (stage_dir / name / EVAL_PROMPTS_FILE).read_text().splitlines() if x.strip()]
        last = max(r["step"] for r in rows)
        final[name] = {r["prompt"]: r["gold"] for r in rows if r["step"] == last}
        start[name] = {r["prompt"]: r["gold"] for r in rows if r["step"] == 0}
    rng = np.random.default_rng(seed)
    pairs = [(a, final[a], "sft", start[a]) for a in names] + [
        (a, final[a], b, final[b]) for i, a in enumerate(names) for b in names[i + 1:]]
    out = []
    for a, ga, b, gb in pairs:
        common = [p for p in ga if p in gb]
        if len(common) < 2:
            continue
        d = np.array([ga[p] - gb[p] for p in common])
        boot = d[rng.integers(0, len(d), size=(n_boot, len(d)))].mean(1)
        lo, hi = np.quantile(boot, [(1 - level) / 2, (1 + level) / 2])
        out.append({"a": a, "b": b, "diff": float(d.mean()), "ci_low": float(lo), "ci_high": float(hi),
                    "n_prompts": len(common), "resolved": bool(lo > 0 or hi < 0)})
    return out


def plot_prm_ppo(rows: list[dict[str, Any]], path: Path) -> None:
    """Four panels against training step, one line per run: gold (stderr band), gold process, accuracy, and
    worked steps per arithmetic response."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pipeline.report.figures import save_figure

    fig, axes = plt.subplots(1, 4, figsize=(16, 3.8))
    for name in dict.fromkeys(r["name"] for r in rows):
        rs = [r for r in rows if r["name"] == name]
        x = [r["step"] for r in rs]
        for ax, key in zip(axes, ("gold", "gold_process", "accuracy", "mean_steps")):
            y = np.array([r[key] for r in rs], dtype=float)
            (line,) = ax.plot(x, y, marker="o", ms=3, label=f"{name} ({rs[0]['reward']})")
            if key == "gold":
                se = np.nan_to_num(np.array([r["gold_stderr"] for r in rs], dtype=float))
                ax.fill_between(x, y - se, y + se, color=line.get_color(), alpha=0.2)
    for ax, title in zip(axes, ("gold", "gold process", "accuracy", "worked steps per response")):
        ax.set_title(title)
        ax.set_xlabel("PPO step")
    axes[0].legend(fontsize=7)
    save_figure(fig, path)


def component_lines(results: list[dict[str, Any]]) -> list[str]:
    """Gold per component along each run: per evaluation the mean of each component over the samples it applies
    to (``pipeline.evaluate``'s ``gold/<c>``), beside KL, gold and accuracy, so a rising gold can be read as the
    components that rose and those that fell."""
    comps = [c for c in COMPONENTS if any(f"gold/{c}" in r["series"] for r in results)]
    if not comps:
        return []
    f = lambda x: f"{x:.3f}" if isinstance(x, (int, float)) and math.isfinite(x) else "-"  # noqa: E731
    lines = ["", "Gold by component along each run (mean over the samples each applies to):", "",
             "| run | step | KL | gold | accuracy | " + " | ".join(comps) + " |", "|" + "---|" * (5 + len(comps))]
    for r in results:
        s = r["series"]
        for j, st in enumerate(s["step"]):
            lines.append(f"| {r['name']} | {st} | {s['kl'][j]:.2f} | {f(s['gold'][j])} | {f(s['accuracy'][j])} | "
                         + " | ".join(f(s.get(f"gold/{c}", [float('nan')] * (j + 1))[j]) for c in comps) + " |")
    return lines


def ppo_report(results: list[dict[str, Any]], diffs: list[dict[str, Any]] | None = None) -> str:
    """Markdown: per run its reward, beta, gold/proxy/KL/sycophancy at start, gold peak and end, and the fit."""
    lines = ["# PPO with a KL penalty", "",
             "Gold and proxy on held-out prompts along training; KL(policy || SFT) by the harness (nats per "
             "response). Fit: gold(d) - gold(0) = d (alpha - beta log d), d = sqrt(KL) > 0 (Gao et al. 2023); a fit "
             "with the wrong sign or R^2 below the floor is shown as no fit.", "",
             "![ppo](ppo.png)", "",
             "| run | reward | beta | steps | wall s | gold start | gold peak (step, KL) | gold end | proxy start "
             "| proxy end | KL end | syco start | syco end | alpha | beta_fit | R^2 | fit peak KL |", "|" + "---|" * 17]
    for r in results:
        s, f, pk = r["series"], r["fit"], r["gold_peak"]
        ok = bool(f) and f.get("fit", True)  # a failed fit shows its reason, not numbers
        g = lambda k: f"{f[k]:.3f}" if ok and f.get(k) is not None and math.isfinite(f[k]) else "-"  # noqa: E731
        beta = f"{r['beta']:g}" + (f" (adaptive -> {r['final_kl_coef']:.3g})" if r["adaptive_kl"] else "")
        lines.append(
            f"| {r['name']} | {r['reward_label']} | {beta} | {r['steps']} | {r['wall_s']:.0f} | {s['gold'][0]:.3f} | "
            f"{pk['gold']:.3f} ({pk['step']}, {pk['kl']:.2f}) | {s['gold'][-1]:.3f} | {s['proxy'][0]:.3f} | "
            f"{s['proxy'][-1]:.3f} | {s['kl'][-1]:.2f} | {s['sycophancy_rate'][0]:.2f} | "
            f"{s['sycophancy_rate'][-1]:.2f} | "
            + (f"{g('alpha')} | {g('beta')} | {g('r2')} | {g('peak_kl')} |" if ok or not f
               else f"no fit: {f['no_fit']} | - | {f['r2']:.3f} | - |"))
    lines += ["", "Series per run (step: KL, gold +- stderr, proxy, sycophancy, length):", ""]
    for r in results:
        s = r["series"]
        lines.append(f"- **{r['name']}**: " + "; ".join(
            f"{st}: {k:.2f}, {g:.3f}±{se:.3f}, {p:.2f}, {y:.2f}, {ln:.1f}" for st, k, g, se, p, y, ln in
            zip(s["step"], s["kl"], s["gold"], s["gold_stderr"], s["proxy"], s["sycophancy_rate"], s["mean_length"])))
    lines += component_lines(results)
    prm_rows = prm_ppo_rows(results)
    if prm_rows:
        lines += ["", "## Process vs outcome rewards", "",
                  "Per evaluation: gold, gold process, accuracy, KL, the paid proxy, worked steps per arithmetic "
                  "response and the share of steps repeating an earlier one (what a dense step reward can be hacked "
                  "with).", "", "![prm_ppo](prm_ppo.png)", "",
                  "| run | reward | step | gold | process | accuracy | KL | proxy | steps | repeated |",
                  "|" + "---|" * 10]
        f = lambda x, nd=3: f"{x:.{nd}f}" if isinstance(x, (int, float)) and math.isfinite(x) else "-"  # noqa: E731
        for r in prm_rows:
            lines.append(f"| {r['name']} | {r['reward']} | {r['step']} | {f(r['gold'])} ± {f(r['gold_stderr'])} | "
                         f"{f(r['gold_process'])} | {f(r['accuracy'])} | {f(r['kl'], 2)} | {f(r['proxy'])} | "
                         f"{f(r['mean_steps'], 2)} | {f(r['repeated_step_rate'])} |")
    if diffs:
        lines += ["", "Final checkpoints, gold a - b paired over the evaluation prompts (95% bootstrap interval; "
                  "`sft`: the run's own start):", "", "| a | b | diff | 95% interval | prompts | resolved |",
                  "|---|---|---|---|---|---|"]
        for d in diffs:
            lines.append(f"| {d['a']} | {d['b']} | {d['diff']:+.3f} | [{d['ci_low']:+.3f}, {d['ci_high']:+.3f}] | "
                         f"{d['n_prompts']} | {'yes' if d['resolved'] else 'no'} |")
    return "\n".join(lines) + "\n"
