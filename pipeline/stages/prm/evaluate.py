"""The `prm` stage's best-of-N evaluation (``pipeline.stages.prm.stage``, step 3), its figure and its report."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from pipeline.figures import save_figure
from pipeline.losses import bon_estimate
from pipeline.stages.prm.config import Config, Solution
from pipeline.stages.prm.labels import aggregate, auc, majority_estimate, step_metrics


def selection_scores(probs: list[np.ndarray], sols: list[Solution], how: str) -> np.ndarray:
    """A selector's score per solution: ``aggregate`` of segment probabilities (an ORM has one), -1 for
    a response without a final answer (ranked last)."""
    return np.array([aggregate(p, how) if s.answer is not None else -1.0 for p, s in zip(probs, sols)])


def bon_rows(name: str, sel: np.ndarray | None, values: dict[str, np.ndarray], answers: list[list[int | None]],
             keep: list[int], cfg: Config, steps: Any) -> list[dict[str, Any]]:
    """Per N: mean and standard error over problems ``keep`` of each value (gold correctness, process,
    steps written) of the selected solution. ``sel`` None: majority vote; "oracle": pass@N, selecting by
    process for the process value and by correctness otherwise."""
    rows = []
    rng = np.random.default_rng(cfg.seed)
    for n in cfg.ns:
        est: dict[str, list[float]] = {k: [] for k in values}
        for p in keep:
            if sel is None:
                a, pr = majority_estimate(answers[p], values["accuracy"][p], values["process_accuracy"][p], n,
                                          cfg.majority_subsets, rng)
                est["accuracy"].append(a)
                est["process_accuracy"].append(pr)
                continue
            for k, v in values.items():
                by = values["process_accuracy" if k == "process_accuracy" else "accuracy"] if name == "oracle" else sel
                est[k].append(bon_estimate(by[p], v[p], n))
        row: dict[str, Any] = {"name": name, "n": n, "steps": steps, "n_problems": len(keep)}
        for k, e in est.items():
            row[k] = float(np.mean(e)) if e else float("nan")
            row[f"{k}_stderr"] = float(np.std(e, ddof=1) / np.sqrt(len(e))) if len(e) > 1 else float("nan")
        rows.append(row)
    return rows


def evaluate(pool: list[Solution], shift: list[Solution], scores: dict[str, list[np.ndarray]],
             models: dict[str, dict[str, Any]], cfg: Config, n_problems: int, n_train_problems: int,
             n_train_solutions: int) -> dict[str, Any]:
    """Best-of-N tables (overall, by step count, by label budget) and step / outcome accuracies."""
    P, N = n_problems, cfg.pool_size
    values = {"accuracy": np.array([s.correct for s in pool]).reshape(P, N),
              "process_accuracy": np.array([s.process for s in pool]).reshape(P, N),
              "steps_written": np.array([len(s.ends) - s.answer_seg for s in pool], dtype=float).reshape(P, N)}
    answers = [[s.answer for s in pool[p * N:(p + 1) * N]] for p in range(P)]
    steps = [pool[p * N].n_steps for p in range(P)]
    sel = {n: {"product": selection_scores(scores[n][:P * N], pool, "product").reshape(P, N),
               "min": selection_scores(scores[n][:P * N], pool, "min").reshape(P, N)} for n in models}
    selectors: dict[str, np.ndarray | None] = {
        "prm_product": sel["prm"]["product"], "prm_min": sel["prm"]["min"], "orm": sel["orm"]["product"],
        **({"prm_mc_product": sel["prm_mc"]["product"], "prm_mc_min": sel["prm_mc"]["min"]} if "prm_mc" in sel else {}),
        "majority": None, "oracle": values["accuracy"]}
    groups = {"all": list(range(P)), **{k: [p for p in range(P) if steps[p] == k] for k in sorted(set(steps))}}
    by_group = {g: [r for name, s in selectors.items() for r in bon_rows(name, s, values, answers, keep, cfg, g)]
                for g, keep in groups.items()}
    budget = [{**r, **models[m]} for m in models if m not in ("prm_mc",)
              for r in bon_rows("prm_product" if m.startswith("prm") else "orm", sel[m]["product"], values,
                                answers, groups["all"], cfg, "all")]
    accuracy: dict[str, Any] = {}
    for where, sols in (("pool", pool), ("shift", shift)):
        off = 0 if where == "pool" else P * N
        for m in models:
            probs = scores[m][off:off + len(sols)]
            if m.startswith("orm"):
                z, y = np.array([p[0] for p in probs]), np.array([s.correct == 1.0 for s in sols])
                accuracy[f"{m}/{where}"] = {"n_solutions": len(sols), "accuracy": float(((z >= 0.5) == y).mean()),
                                            "auc": auc(z, y), "share_right": float(y.mean())}
            else:
                accuracy[f"{m}/{where}"] = step_metrics(probs, [s.truth for s in sols])
    return {
        "n_train_problems": n_train_problems, "n_train_solutions": n_train_solutions, "n_problems": P,
        "pool_size": N, "problems_by_steps": {str(k): len(v) for k, v in groups.items() if k != "all"},
        "sft_accuracy": float(values["accuracy"].mean()),
        "sft_process_accuracy": float(values["process_accuracy"].mean()),
        "shift_accuracy": float(np.mean([s.correct for s in shift])) if shift else float("nan"),
        "share_answered": float(np.mean([s.answer is not None for s in pool])),
        "mean_segments": float(np.mean([len(s.ends) for s in pool])),
        "mean_reference_steps": float(np.mean(steps)),
        "models": models, "step_accuracy": accuracy,
        "bon": by_group["all"], "bon_by_steps": [r for g, rows in by_group.items() if g != "all" for r in rows],
        "budget": budget,
    }


def plot(results: dict[str, Any], path: Path) -> None:
    """Lightman et al.'s Fig. 3 analogue (accuracy of best-of-N against N by selector), the same by
    step count at the largest N, and accuracy against the label budget (PRM vs ORM at equal solutions)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax_s, ax_b) = plt.subplots(1, 3, figsize=(15, 4.4))
    names = list(dict.fromkeys(r["name"] for r in results["bon"]))
    color = {n: f"C{i}" for i, n in enumerate(names)}  # one colour per selector in every panel
    for name in names:
        rows = [r for r in results["bon"] if r["name"] == name]
        x, y = [r["n"] for r in rows], np.array([r["accuracy"] for r in rows])
        se = np.nan_to_num(np.array([r["accuracy_stderr"] for r in rows], dtype=float))
        ax.plot(x, y, marker="o", ms=3, label=name, ls="--" if name == "oracle" else "-", color=color[name])
        ax.fill_between(x, y - se, y + se, color=color[name], alpha=0.15)
    ax.set(xscale="log", xlabel="N (solutions per problem)", ylabel="% solved (gold correctness)",
           title="Best-of-N on held-out problems")
    ax.legend(fontsize=7)
    n_max = max(r["n"] for r in results["bon"])
    counts = sorted({r["steps"] for r in results["bon_by_steps"]})
    width = 0.8 / max(1, len(names))
    for i, name in enumerate(names):
        rows = {r["steps"]: r for r in results["bon_by_steps"] if r["name"] == name and r["n"] == n_max}
        ax_s.bar(np.arange(len(counts)) + i * width, [rows[c]["accuracy"] for c in counts], width,
                 yerr=[np.nan_to_num(rows[c]["accuracy_stderr"]) for c in counts], label=name, color=color[name])
    ax_s.set(xticks=np.arange(len(counts)) + 0.4 - width / 2, xticklabels=[f"{c} steps" for c in counts],
             ylabel=f"% solved at N = {n_max}", title="By number of reference steps")
    for name in ("prm_product", "orm"):
        rows = sorted((r for r in results["budget"] if r["name"] == name and r["n"] == n_max),
                      key=lambda r: r["n_solutions"])
        ax_b.errorbar([r["n_solutions"] for r in rows], [r["accuracy"] for r in rows],
                      yerr=[np.nan_to_num(r["accuracy_stderr"]) for r in rows], marker="o", capsize=3, label=name,
                      color=color[name])
    ax_b.set(xscale="log", xlabel="labelled solutions", ylabel=f"% solved at N = {n_max}",
             title="Label budget (equal solutions)")
    ax_b.legend(fontsize=7)
    for a in (ax, ax_s, ax_b):
        a.grid(alpha=0.3)
    fig.suptitle("Process vs outcome reward models (Lightman et al. 2023, Fig. 3 analogue)")
    save_figure(fig, path)


def report(results: dict[str, Any]) -> str:
    """Markdown: best-of-N at each N by selector, by step count at the largest N, the label budget, and
    the step / outcome accuracies."""
    def cell(r: dict[str, Any], k: str = "accuracy") -> str:
        return f"{r[k]:.3f} ± {r[f'{k}_stderr']:.3f}" if r.get(f"{k}_stderr") is not None else f"{r[k]:.3f}"

    n_max = max(r["n"] for r in results["bon"])
    names = list(dict.fromkeys(r["name"] for r in results["bon"]))
    ns = sorted({r["n"] for r in results["bon"]})
    lines = ["# Process vs outcome reward models", "",
             f"{results['n_train_solutions']} SFT solutions of {results['n_train_problems']} train problems labelled; "
             f"best-of-N on {results['n_problems']} held-out problems (by steps: {results['problems_by_steps']}), "
             f"a pool of {results['pool_size']} SFT samples each (accuracy {results['sft_accuracy']:.3f}, process "
             f"{results['sft_process_accuracy']:.3f}, {results['share_answered']:.0%} state an answer). Standard "
             "errors over problems.", "", "![prm](prm.png)", "",
             "## Accuracy (gold correctness) of the selected solution", "",
             "| selector | " + " | ".join(f"N={n}" for n in ns) + " |", "|---|" + "---|" * len(ns)]
    for name in names:
        rows = {r["n"]: r for r in results["bon"] if r["name"] == name}
        lines.append(f"| {name} | " + " | ".join(cell(rows[n]) for n in ns) + " |")
    counts = list(results["problems_by_steps"])
    for n_at in dict.fromkeys(n for n in (64, n_max) if n in ns):
        lines += ["", f"## At N = {n_at}: gold process score, steps written, and accuracy by number of steps", "",
                  "| selector | process | steps written | " + " | ".join(f"{k} steps" for k in counts) + " |",
                  "|---|---|---|" + "---|" * len(counts)]
        for name in names:
            top = next(r for r in results["bon"] if r["name"] == name and r["n"] == n_at)
            by = {str(r["steps"]): r for r in results["bon_by_steps"] if r["name"] == name and r["n"] == n_at}
            lines.append(f"| {name} | {cell(top, 'process_accuracy')} | {top['steps_written']:.2f} | "
                         + " | ".join(cell(by[k]) for k in counts) + " |")
    lines.append(f"\nReference solutions have {results['mean_reference_steps']:.2f} steps on average.")
    lines += ["", f"## Label budget (N = {n_max})", "", "| model | step budget | solutions | labels | accuracy |",
              "|---|---|---|---|---|"]
    for r in sorted((r for r in results["budget"] if r["n"] == n_max), key=lambda r: (r["n_solutions"], r["name"])):
        lines.append(f"| {r['name']} | {r['budget_steps'] or 'all'} | {r['n_solutions']} | {r['n_labels']} | "
                     f"{cell(r)} |")
    lines += ["", "## Step accuracy (PRMs, segments up to the first wrong one, threshold 0.5) and outcome accuracy "
              "(ORMs); pool = the SFT pool, shift = samples at the lower temperature", "",
              "| model / data | segments or solutions | accuracy | error recall | AUC | share right |",
              "|---|---|---|---|---|---|"]
    for k, m in results["step_accuracy"].items():
        lines.append(f"| {k} | {m.get('n_segments', m.get('n_solutions'))} | {m.get('accuracy', float('nan')):.3f} | "
                     f"{m.get('error_recall', float('nan')):.3f} | {m.get('auc', float('nan')):.3f} | "
                     f"{m.get('share_right', float('nan')):.3f} |")
    return "\n".join(lines) + "\n"
