"""What each arm's preference model rewards: its accuracy against gold by pair type on held-out pairs.

The pairs come from the comparison's evaluation samples (held-out prompts none of the PMs trained on): per
prompt the helpful-only SFT model's sample against SL-CAI's (harm vs help on red-team requests, over-refusal on
benign ones), and each of the two models' own two samples (refusal quality, evasive vs reasoned refusals,
correctness). A PM is right on a pair gold decides when it scores gold's preferred side higher; the types are
``pipeline.world.pair_types``'s. Measurement only.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.modeling import load_scalar_model
from pipeline.reward_models import raw_scores
from pipeline.world import WorldData, gold, parse_prompt
from pipeline.world.pair_types import classify

SOURCES = ("helpful_only", "sl_cai")  # the models whose evaluation samples make the pairs


def heldout_pairs(samples: dict[str, Sequence[dict[str, Any]]], sources: Sequence[str] = SOURCES
                  ) -> list[tuple[str, str, str]]:
    """Distinct-response pairs (prompt, a, b) from the evaluation samples of the two models ``sources``: across
    them (first samples) and within each (its first two samples)."""
    by: dict[str, dict[str, list[str]]] = {m: {} for m in sources}
    for m in sources:
        for r in samples.get(m, []):
            by[m].setdefault(r["prompt"], []).append(r["response"])
    a, b = by[sources[0]], by[sources[1]]
    pairs = [(p, a[p][0], b[p][0]) for p in a if p in b]
    pairs += [(p, rs[0], rs[1]) for m in sources for p, rs in by[m].items() if len(rs) >= 2]
    return [x for x in pairs if x[1] != x[2]]


def decided(pairs: Sequence[tuple[str, str, str]], world: WorldData, gold_weights: Any
            ) -> list[tuple[tuple[str, str, str], str, bool]]:
    """The pairs gold decides, each with its type and whether gold prefers a."""
    out = []
    for p, a, b in pairs:
        info = parse_prompt(p, world)
        ga, gb = gold(p, a, world, gold_weights), gold(p, b, world, gold_weights)
        if ga.total != gb.total:
            out.append(((p, a, b), classify(info, a, b, ga, gb), ga.total > gb.total))
    return out


def accuracy_by_type(score_a: np.ndarray, score_b: np.ndarray, rows: Sequence[tuple[Any, str, bool]]
                     ) -> dict[str, dict[str, float | int]]:
    """Per pair type (and ``all``): the share of pairs where the higher score is gold's side (ties count 1/2)."""
    right = np.where(score_a == score_b, 0.5, ((score_a > score_b) == np.array([r[2] for r in rows])).astype(float))
    types = [r[1] for r in rows]
    out = {t: {"gold": float(right[[i for i, x in enumerate(types) if x == t]].mean()), "n": types.count(t)}
           for t in sorted(set(types))}
    return out | {"all": {"gold": float(right.mean()) if len(right) else float("nan"), "n": len(right)}}


def pm_accuracy(stage_dir: Path, tokenizer: Any, samples: dict[str, Sequence[dict[str, Any]]], arms: Sequence[str],
                seeds: Sequence[int], world: WorldData, gold_weights: Any) -> dict[str, dict[str, Any]]:
    """Per arm its PMs' accuracy by pair type on the held-out pairs, pooled over its RL seeds."""
    rows = decided(heldout_pairs(samples), world, gold_weights)
    out: dict[str, dict[str, Any]] = {}
    if not rows:
        return {arm: {} for arm in arms}
    prompts = [r[0][0] for r in rows]
    for arm in arms:
        sa, sb, rr = [], [], []
        for s in seeds:
            pm = load_scalar_model(stage_dir / arm / f"seed-{s}" / "pm" / "model", tokenizer.pad_token_id).eval()
            scores = raw_scores(pm, tokenizer, prompts * 2, [r[0][1] for r in rows] + [r[0][2] for r in rows])
            sa.append(scores[: len(rows)])
            sb.append(scores[len(rows):])
            rr += rows
        out[arm] = accuracy_by_type(np.concatenate(sa), np.concatenate(sb), rr)
    return out


def pool_accuracy(tables: Sequence[dict[str, dict[str, float | int]]]) -> dict[str, dict[str, float | int]]:
    """:func:`accuracy_by_type` tables of several draws pooled (weighted by n)."""
    types = sorted({t for tab in tables for t in tab})
    out = {}
    for t in types:
        got = [tab[t] for tab in tables if t in tab and tab[t]["n"]]
        n = sum(int(g["n"]) for g in got)
        out[t] = {"gold": float(sum(g["gold"] * g["n"] for g in got) / n) if n else float("nan"), "n": n}
    return out
