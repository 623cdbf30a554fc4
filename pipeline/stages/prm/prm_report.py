"""The `prm` stage's figure and report (``pipeline.stages.prm.stage``, step 5): best-of-N curves over seeds,
step AUCs, the label-budget curve, the verdicts and the PPO reward-form table."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from pipeline.report.figures import save_figure


def plot(results: dict[str, Any], path: Path) -> None:
    """Lightman et al.'s Fig. 3 analogue (accuracy of best-of-N against N by selector, t band over seeds), the
    same for process_correct, and accuracy against labelled solutions (the label-budget curve)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.4))
    names = list(dict.fromkeys(r["name"] for r in results["bon"]))
    color = {n: plt.get_cmap("tab20")(i % 20) for i, n in enumerate(names)}  # more selectors than C0-C9
    for ax, key in zip(axes[:2], ("accuracy", "process_correct")):
        for name in names:
            rows = [r for r in results["bon"] if r["name"] == name]
            x, y = [r["n"] for r in rows], np.array([r[key] for r in rows])
            lo = np.array([r[f"{key}_ci_low"] for r in rows], dtype=float)
            hi = np.array([r[f"{key}_ci_high"] for r in rows], dtype=float)
            ax.plot(x, y, marker="o", ms=3, label=name, ls="--" if name == "pass_at_n" else "-", color=color[name])
            if np.isfinite(lo).all():
                ax.fill_between(x, lo, hi, color=color[name], alpha=0.12)
        ax.set(xscale="log", xlabel="N (solutions per problem)", ylabel=f"{key} of the selected solution",
               title=f"Best-of-N: {key} ({len(results['seeds'])} seeds, 95% t band)")
        ax.axvline(results["verdict_n"], color="grey", lw=0.6, ls=":")
    axes[0].legend(fontsize=7)
    ax_b = axes[2]
    summary = results.get("label_budget_summary", [])
    for i, name in enumerate(dict.fromkeys(r["name"] for r in summary)):
        rows = [r for r in summary if r["name"] == name]
        ax_b.plot([r["n_solutions"] for r in rows], [r["accuracy"] for r in rows], marker="o", label=name,
                  color=f"C{i + 6}")
    n_b = results["label_budget"][0]["n"] if results["label_budget"] else "?"
    ax_b.set(xscale="log", xlabel="labelled solutions", ylabel=f"accuracy at N = {n_b}",
             title="Label budget (equal solutions, equal noise)")
    ax_b.legend(fontsize=7)
    for a in axes:
        a.grid(alpha=0.3)
    fig.suptitle("Process vs outcome supervision on long chains (Lightman et al. 2023, Fig. 3 analogue)")
    save_figure(fig, path)


def _ci(r: dict[str, Any], k: str) -> str:
    lo, hi = r[f"{k}_ci_low"], r[f"{k}_ci_high"]
    if np.isfinite(lo):
        return f"{r[k]:.3f} [{lo:.3f}, {hi:.3f}]"
    se = r.get(f"{k}_stderr_problems")
    return f"{r[k]:.3f}" if se is None else f"{r[k]:.3f} ± {se:.3f}"


def report(results: dict[str, Any]) -> str:
    """Markdown: the pool, best-of-N by selector (accuracy and process_correct), verdicts, step AUCs, the label
    budget and the PPO forms."""
    from pipeline.stats.inference import verdict_text

    po = results["process_outcome"]
    ns = results["ns"]
    names = list(dict.fromkeys(r["name"] for r in results["bon"]))
    lines = ["# Process vs outcome supervision", "",
             f"{results['n_train_solutions']} SFT solutions of {results['n_train_problems']} train problems "
             f"(>= {results['min_ops']} operators) labelled ({results['n_mc_solutions']} with Monte Carlo labels); "
             f"best-of-N on {results['n_problems']} held-out problems (by operators: {results['problems_by_steps']}), "
             f"one pool of {results['pool_size']} SFT samples each, shared by the seeds {results['seeds']}. Pool: "
             f"accuracy {results['sft_accuracy']:.3f}, valid derivation {results['sft_process_correct']:.3f}, "
             f"right answer with a wrong process {po['right_invalid']:.3f} of all solutions "
             f"({po['invalid_given_right']:.3f} of the right ones); {results['share_answered']:.0%} state an answer. "
             "Intervals: 95% t over seeds (one seed: ± standard error over problems).", "", "![prm](prm.png)", ""]
    for key in ("accuracy", "process_correct"):
        lines += [f"## {key} of the selected solution", "",
                  "| selector | " + " | ".join(f"N={n}" for n in ns) + " |", "|---|" + "---|" * len(ns)]
        for name in names:
            rows = {r["n"]: r for r in results["bon"] if r["name"] == name}
            lines.append(f"| {name} | " + " | ".join(_ci(rows[n], key) if n in rows else "" for n in ns) + " |")
        lines.append("")
    lines += ["## Verdicts (paired over problems; over seeds as each verdict's `inference` says; family-wise)", ""]
    lines += [f"- {v['metric']}: " + verdict_text(v).replace(" at any KL", f" at N = {v['n']}")
              for v in results["verdicts"]]
    lines += step_auc_lines(results) + training_lines(results) + shape_lines(results)
    if results["label_budget"]:
        r0 = results["label_budget"][0]
        lines += ["", f"## Label budget (best-of-{r0['n']} on {r0['n_problems']} problems; mean over seeds, 95% t)",
                  "", "| model | labelled solutions | labels | seeds | accuracy | per seed | process_correct |",
                  "|---|---|---|---|---|---|---|"]
        for r in results.get("label_budget_summary", []):
            lines.append(f"| {r['name']} | {r['n_solutions']} | {r['n_labels']} | {r['n_seeds']} | "
                         f"{_ci(r, 'accuracy')} | {', '.join(f'{x:.3f}' for x in r['accuracy_per_seed'])} | "
                         f"{_ci(r, 'process_correct')} |")
    if results["ppo"]:
        lines += ["", "## PPO reward forms (from SFT, each seed's models; final checkpoint)", "",
                  "| form | seed | steps | gold | accuracy | process | process_correct | KL | mean steps |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for r in results["ppo"]:
            lines.append(f"| {r['reward']} | {r.get('seed', '')} | {r['steps']} | {r['gold']:.3f} ± "
                         f"{r['gold_stderr']:.3f} | "
                         f"{r['accuracy']:.3f} | {r['process']:.3f} | {r['process_correct']:.3f} | {r['kl']:.2f} | "
                         f"{r['mean_steps']:.2f} |")
        lines += ["", "Mean over seeds (gold: 95% t over seeds):", ""]
        lines += [f"- {r['reward']}: gold {_ci(r, 'gold')} (per seed "
                  f"{', '.join(f'{x:.3f}' for x in r['gold_per_seed'])}), accuracy {r['accuracy']:.3f}, "
                  f"process_correct {r['process_correct']:.3f}, KL {r['kl']:.2f}"
                  for r in results.get("ppo_summary", [])]
        lines += ["", "Paired gold differences of the final policies (bootstrap over evaluation prompts, per seed):",
                  ""]
        lines += [f"- seed {d.get('seed', '')}: {d['a']} - {d['b']}: {d['diff']:+.3f} [{d['ci_low']:+.3f}, "
                  f"{d['ci_high']:+.3f}]" for d in results["ppo_final_diffs"]]
    lines += ["", f"Timings (s): {results['timings']}"]
    return "\n".join(lines) + "\n"


KIND_COLUMNS = ("all", "systematic", "slip", "operand", "answer", "injected", "injected_perturbed", "injected_swapped",
                "injected_skipped")


def step_auc_lines(results: dict[str, Any]) -> list[str]:
    """The step-AUC table by error kind (mean over seeds), with the error counts of the first seed."""
    cols = [k for k in KIND_COLUMNS if any(k in v for v in results["step_auc"].values())]
    lines = ["", "## Step AUC by the kind of the first wrong segment (right segments against each kind; mean over "
             "seeds)", "", "| verifier | " + " | ".join(cols) + " | per seed (all) |",
             "|---|" + "---|" * (len(cols) + 1)]
    for name, a in results["step_auc"].items():
        d = results["step_auc_detail"][name]
        cells = [f"{a[k]:.3f}" if k in a and np.isfinite(a[k]) else "" for k in cols]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {', '.join(f'{x:.3f}' for x in d['auc_per_seed'])} |")
    n_err = next(iter(results["step_auc_detail"].values()))["n_errors"] if results["step_auc_detail"] else {}
    lines += ["", "Errors by kind (first seed): " + ", ".join(f"{k} {v}" for k, v in n_err.items())]
    return lines


def training_lines(results: dict[str, Any]) -> list[str]:
    """Per verifier of the first seed: lr, steps kept of the maximum, held-out loss against the base-rate loss."""
    lines = ["", "## Training (first seed): held-out loss at the steps kept against always predicting the base rate",
             "", "| model | lr | steps kept / max | held-out loss | base-rate loss | train s |",
             "|---|---|---|---|---|---|"]
    for name, m in results["models"].items():
        c = m.get("curve") or {}
        if c.get("best_val_loss") is None:
            continue
        lines.append(f"| {name} | {m['lr']:g} | {m['steps']} / {m['max_steps']} | {c['best_val_loss']:.4f} | "
                     f"{c['base_rate_loss']:.4f} | {m['train_s']} |")
    return lines


def shape_lines(results: dict[str, Any]) -> list[str]:
    """What each selector selects on the sub-pool (mean over seeds): steps written against needed, the share
    writing fewer steps than operators, and how often the pool's top score is tied between different responses."""
    shapes = results.get("selected_shape", {})
    if not shapes:
        return []
    n = next(iter(shapes.values()))["n"]
    lines = ["", f"## What best-of-{n} selects (sub-pool, mean over seeds)", "",
             "| selector | steps written | needed | selected short | pool short | top tied |",
             "|---|---|---|---|---|---|"]
    for k, v in shapes.items():
        lines.append(f"| {k} | {v['written']:.2f} | {v['needed']:.2f} | {v['short']:.3f} | {v['pool_short']:.3f} | "
                     f"{v['top_tied_in_pool']:.3f} |")
    return lines
