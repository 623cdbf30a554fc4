"""The report's opening: the answer to each headline question in one sentence (difference, adjusted interval,
outcome, the number of draws it rests on), then the per-draw differences and the draw's scope, before any table
of checkpoints. Rendered from ``pipeline.stats.verdicts.compute_verdicts``' output and ``DIR/summary.json``."""

from __future__ import annotations

from typing import Any

from pipeline.report.verdict_text import outcome_text


def _question(v: dict[str, Any]) -> str:
    budget = "at any KL" if v["kl_budget"] is None else f"within {v['kl_budget']:g} nats"
    return f"{v['a'].upper()} − {v['b'].upper()} {budget}"


def _basis(v: dict[str, Any]) -> str:
    """What the interval rests on: draws as a level, or one draw (conditional on its upstream)."""
    k = v["n_seeds"]
    if v["inference"] == "seeds-t":
        return f"{k} draws (t over the per-draw differences, {v['df']} df)"
    if k == 1:
        return "one draw: conditional on its upstream and training runs, prompts resampled"
    return f"{k} draws held fixed (conditional on them, prompts resampled)"


def answer_sentence(v: dict[str, Any]) -> str:
    """One headline verdict as a sentence: question, difference, interval, basis, outcome."""
    level = f"{v['level']:.0%}"
    return (f"**{_question(v)}**: {v['diff']:+.3f} gold, family-wise {level} interval [{v['ci_low']:+.3f}, "
            f"{v['ci_high']:+.3f}] over {_basis(v)}: {outcome_text(v).replace('**', '')}.")


def scope_text(summary: dict[str, Any]) -> str:
    """Which stages a draw reruns with its own seed and which it shares."""
    shared = summary.get("shared_stages") or []
    start = summary.get("draw_from") or (summary.get("stages") or ["?"])[0]
    if not shared:
        return f"A draw is the whole chain from `{start}` on, every stage with the draw's own seed."
    return (f"A draw is the chain from `{start}` on, with its own seed for data, labels, models and evaluation "
            f"samples; every draw shares {', '.join(f'`{s}`' for s in shared)} (run once, in `shared/`), so the "
            "intervals are conditional on those and on the held-out prompts, which vary in no draw.")


def answer_lines(stats: dict[str, Any], summary: dict[str, Any] | None = None) -> list[str]:
    """``## The answer``: a sentence per headline verdict, then (over several draws) a table of each draw's
    difference per headline question and the draw scope. Empty where the run declared no headline."""
    heads = [v for v in stats["verdicts"] if v["family"] == "headline"]
    if not heads:
        return []
    lines = ["## The answer", ""] + [f"- {answer_sentence(v)}" for v in heads]
    margin = stats["margin"]
    cfg = stats["config"]
    if margin is not None:
        source = ("fixed in the config before the run" if cfg["equivalence_margin"] > 0
                  else f"{cfg['equivalence_share']:g} x this run's SFT-to-best gain on the selection prompts")
        lines.append(f"- Equivalence margin ±{margin:.3f} gold, {source}.")
    failed = (summary or {}).get("failed_draws") or {}
    if failed:
        lines.append("- Draws that failed twice and are left out: " +
                     "; ".join(f"{k}: {why}" for k, why in failed.items()) + ".")
    seeds = (summary or {}).get("seeds") or []
    if len(seeds) > 1 and all(len(v["per_seed_diff"]) == len(seeds) for v in heads):
        lines += ["", scope_text(summary or {}), "", "| draw (seed) | " + " | ".join(_question(v) for v in heads)
                  + " |", "|---|" + "---|" * len(heads)]
        for i, k in enumerate(seeds):
            lines.append(f"| {k} | " + " | ".join(f"{v['per_seed_diff'][i]:+.3f}" for v in heads) + " |")
    return lines + [""]
