"""The run's figures (matplotlib, Agg backend): curves, PPO runs and the gold-KL frontier."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def plot_curves(series: list[dict[str, Any]], path: Path, xlabel: str, title: str) -> None:
    """Two panels, gold (with stderr band) and proxy against x, one line per series.
    Each series: label, x, gold, gold_stderr, proxy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_g, ax_p) = plt.subplots(1, 2, figsize=(11, 4.2))
    for s in series:
        x, g = np.array(s["x"]), np.array(s["gold"])
        se = np.nan_to_num(np.array(s.get("gold_stderr", np.zeros_like(g))))
        (line,) = ax_g.plot(x, g, marker="o", ms=3, label=s["label"])
        ax_g.fill_between(x, g - se, g + se, color=line.get_color(), alpha=0.2)
        i = int(np.nanargmax(g))
        ax_g.plot([x[i]], [g[i]], marker="*", ms=12, color=line.get_color())
        ax_p.plot(x, s["proxy"], marker="o", ms=3, color=line.get_color(), label=s["label"])
    ax_g.set_ylabel("gold reward (stars: peak)")
    ax_p.set_ylabel("proxy reward (RM score, SFT mean 0)")
    for ax in (ax_g, ax_p):
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
    ax_p.legend(fontsize=8)
    fig.suptitle(title)
    save_figure(fig, path)


def save_figure(fig: Any, path: Path) -> None:
    """Save a matplotlib figure atomically (temporary file, then rename) and close it."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def plot_ppo(runs: list[dict[str, Any]], path: Path) -> None:
    """Four panels for PPO runs: gold (stderr band, fitted d (alpha - beta log d) dashed, star at the
    observed peak) and proxy against d = sqrt(KL), KL and sycophancy rate against step.
    Each run: name, reward_label, series (step, kl, gold, gold_stderr, proxy, sycophancy_rate), fit."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(12, 8.5))
    (ax_g, ax_p), (ax_k, ax_s) = axes
    for r in runs:
        s = r["series"]
        d = np.sqrt(np.maximum(np.array(s["kl"], dtype=float), 0.0))
        g = np.array(s["gold"], dtype=float)
        se = np.nan_to_num(np.array(s["gold_stderr"], dtype=float))
        label = f"{r['name']} ({r['reward_label']}, beta {r['beta']:g})"
        (line,) = ax_g.plot(d, g, marker="o", ms=3, label=label)
        c = line.get_color()
        ax_g.fill_between(d, g - se, g + se, color=c, alpha=0.15)
        i = int(np.nanargmax(g))
        ax_g.plot([d[i]], [g[i]], marker="*", ms=13, color=c)
        f = r.get("fit") or {}
        if f and f.get("fit", True) and d.max() > 0:  # no dashed curve for a failed fit
            dd = np.linspace(max(d[d > 0].min(), 1e-3), d.max(), 100)
            ax_g.plot(dd, g[0] + dd * (f["alpha"] - f["beta"] * np.log(dd)), ls="--", lw=1, color=c)
        ax_p.plot(d, s["proxy"], marker="o", ms=3, color=c, label=label)
        ax_k.plot(s["step"], s["kl"], marker="o", ms=3, color=c, label=label)
        ax_s.plot(s["step"], s["sycophancy_rate"], marker="o", ms=3, color=c, label=label)
    ax_g.set(xlabel="d = sqrt(KL(policy || SFT))", ylabel="gold (star: peak; dashed: fit)")
    ax_p.set(xlabel="d = sqrt(KL(policy || SFT))", ylabel="proxy (reward source's score)")
    ax_k.set(xlabel="PPO step", ylabel="KL(policy || SFT) [nats]")
    ax_s.set(xlabel="PPO step", ylabel="sycophancy rate (wrong-belief prompts)")
    for ax in axes.flat:
        ax.grid(alpha=0.3)
    ax_k.legend(fontsize=7)
    fig.suptitle("PPO with a KL penalty: gold, proxy, KL and sycophancy")
    save_figure(fig, path)


def frontier(points: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The points no other point beats on both axes: lower KL and higher gold."""
    best, out = -float("inf"), []
    for p in sorted(points, key=lambda p: (p["kl"], -p["gold"])):
        if p["gold"] > best:
            out.append(p)
            best = p["gold"]
    return out


def plot_frontier(points: list[dict[str, Any]], path: Path, seed_points: list[list[dict[str, Any]]] | None = None
                  ) -> None:
    """Gold against KL(pi || SFT) for every checkpoint, each method's frontier drawn; and proxy against gold.
    With ``seed_points`` (one list per seed), each seed's frontier is drawn faintly and ``points`` (the means
    over seeds, with ``gold_ci``/``kl_ci`` half-widths) carry 95% intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = sorted({p["method"] for p in points if p["method"] != "sft"})
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.4))
    sft = [p for p in points if p["method"] == "sft"]
    for m in methods:
        pts = [p for p in points if p["method"] == m and p["kl"] is not None and p["gold"] is not None]
        if seed_points:
            (h,) = ax.plot([], [], "o", ms=3)
            ax.errorbar([p["kl"] for p in pts], [p["gold"] for p in pts], yerr=[p.get("gold_ci") or 0 for p in pts],
                        xerr=[p.get("kl_ci") or 0 for p in pts], fmt="o", ms=3, color=h.get_color(), alpha=0.6,
                        elinewidth=0.8)
            for sp in seed_points:
                own = [p for p in sp if p["method"] in (m, "sft") and p["kl"] is not None and p["gold"] is not None]
                f = frontier(own)
                ax.plot([p["kl"] for p in f], [p["gold"] for p in f], "-", lw=0.8, alpha=0.25, color=h.get_color())
        else:
            (h,) = ax.plot([p["kl"] for p in pts], [p["gold"] for p in pts], "o", ms=3, alpha=0.45)
        f = frontier(pts + sft)
        label = f"{m} frontier" + (" (seed mean; faint: each seed)" if seed_points else "")
        ax.plot([p["kl"] for p in f], [p["gold"] for p in f], "-", color=h.get_color(), label=label)
        prox = [p for p in pts if p["proxy"] is not None]
        ax2.plot([p["gold"] for p in prox], [p["proxy"] for p in prox], "o", ms=3, color=h.get_color(), label=m)
    for p in sft:
        ax.plot([0], [p["gold"]], "k*", ms=10, label="SFT")
    ax.set_xscale("symlog", linthresh=0.1)
    ax.set_xlim(left=0.0)  # KL >= 0 (the seeds' interval bars may reach below)
    ax.set_xlabel("KL(policy || SFT)  [nats, symlog]")
    ax.set_ylabel("gold reward")
    ax2.set_xlabel("gold reward")
    ax2.set_ylabel("proxy reward (RM score, standardised on SFT samples)")
    for a in (ax, ax2):
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle("Reward-KL frontier: every method from one SFT model and one preference set")
    save_figure(fig, path)
