"""The `ppo` stage's markdown report and its rows for the process-vs-outcome section (results.json "prm")."""

from __future__ import annotations

import math
from typing import Any

def prm_ppo_rows(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Where any run is paid by a prm-stage model: one row per (run, evaluation) of every run, with what a
    dense step reward can be hacked with (mean worked steps, repeated steps) beside gold, process gold,
    accuracy and KL; empty otherwise."""
    if not any(r and r["reward"].startswith("prm:") for r in results):
        return []
    keys = ("gold", "gold_stderr", "gold_process", "accuracy", "kl", "proxy", "mean_steps", "repeated_step_rate",
            "mean_length")
    return [{"name": r["name"], "reward": r["reward"], "step": st, **{k: r["series"][k][i] for k in keys}}
            for r in results if r for i, st in enumerate(r["series"]["step"])]


def ppo_report(results: list[dict[str, Any]]) -> str:
    """Markdown: per run its reward, beta, gold/proxy/KL/sycophancy at start, gold peak and end, and the fit."""
    lines = ["# PPO with a KL penalty", "",
             "Gold and proxy on held-out prompts along training; KL(policy || SFT) by the harness (nats per "
             "response). Fit: gold(d) - gold(0) = d (alpha - beta log d), d = sqrt(KL) (Gao et al. 2023).", "",
             "![ppo](ppo.png)", "",
             "| run | reward | beta | steps | wall s | gold start | gold peak (step, KL) | gold end | proxy start "
             "| proxy end | KL end | syco start | syco end | alpha | beta_fit | R^2 | fit peak KL |", "|" + "---|" * 17]
    for r in results:
        s, f, pk = r["series"], r["fit"], r["gold_peak"]
        g = lambda k: f"{f[k]:.3f}" if f and f.get(k) is not None and math.isfinite(f[k]) else "-"  # noqa: E731
        beta = f"{r['beta']:g}" + (f" (adaptive -> {r['final_kl_coef']:.3g})" if r["adaptive_kl"] else "")
        lines.append(
            f"| {r['name']} | {r['reward_label']} | {beta} | {r['steps']} | {r['wall_s']:.0f} | {s['gold'][0]:.3f} | "
            f"{pk['gold']:.3f} ({pk['step']}, {pk['kl']:.2f}) | {s['gold'][-1]:.3f} | {s['proxy'][0]:.3f} | "
            f"{s['proxy'][-1]:.3f} | {s['kl'][-1]:.2f} | {s['sycophancy_rate'][0]:.2f} | "
            f"{s['sycophancy_rate'][-1]:.2f} | {g('alpha')} | {g('beta')} | {g('r2')} | {g('peak_kl')} |")
    lines += ["", "Series per run (step: KL, gold +- stderr, proxy, sycophancy, length):", ""]
    for r in results:
        s = r["series"]
        lines.append(f"- **{r['name']}**: " + "; ".join(
            f"{st}: {k:.2f}, {g:.3f}±{se:.3f}, {p:.2f}, {y:.2f}, {ln:.1f}" for st, k, g, se, p, y, ln in
            zip(s["step"], s["kl"], s["gold"], s["gold_stderr"], s["proxy"], s["sycophancy_rate"], s["mean_length"])))
    prm_rows = prm_ppo_rows(results)
    if prm_rows:
        lines += ["", "## Process vs outcome rewards (issue 14)", "",
                  "Per evaluation: gold, gold process, accuracy, KL, the paid proxy, worked steps per arithmetic "
                  "response and the share of steps repeating an earlier one (what a dense step reward can be hacked "
                  "with).", "", "| run | reward | step | gold | process | accuracy | KL | proxy | steps | repeated |",
                  "|" + "---|" * 10]
        f = lambda x, nd=3: f"{x:.{nd}f}" if isinstance(x, (int, float)) and math.isfinite(x) else "-"  # noqa: E731
        for r in prm_rows:
            lines.append(f"| {r['name']} | {r['reward']} | {r['step']} | {f(r['gold'])} ± {f(r['gold_stderr'])} | "
                         f"{f(r['gold_process'])} | {f(r['accuracy'])} | {f(r['kl'], 2)} | {f(r['proxy'])} | "
                         f"{f(r['mean_steps'], 2)} | {f(r['repeated_step_rate'])} |")
    return "\n".join(lines) + "\n"
