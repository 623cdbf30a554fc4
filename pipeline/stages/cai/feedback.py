"""AI feedback of RL-CAI, and how right it is: labels under every principle, the draw of one principle
per pair, and the measurement of labels, critiques and choices against gold and against the rule table.

* :func:`label_matrix`: the feedback model's soft label P(a preferred) of every pair under every principle (one
  forward pass per pair, principle and order), so the labels of both routings (``constitution.principles_for``:
  ``all``, the first runs, and ``by_kind``) come from the same passes and differ only in which principle is drawn.
* :func:`draw`: the principle of each pair, seeded, from those its routing allows.
* :func:`feedback_quality` (measurement only, gold and a simulated labeler asked here): agreement with gold on the
  pairs gold decides, by principle kind and by pair type (``pipeline.world.pair_types``: ``harm_vs_help`` =
  refusal vs help, ``refusal_quality`` = refusal vs refusal, ``over_refusal`` = benign help vs over-refusal), for
  the labels of both routings and for the human arm's labeler; calibration; the share of near-ties.
* :func:`critic_accuracy`: the critic is a distilled rule table (the pretraining corpus's critiques come from
  ``constitution.true_critique``); how often its critiques (SL-CAI chains) and its choices (these labels) say what
  the table says, per principle kind, on responses whose category the parser can name.
"""

from __future__ import annotations

import random
from collections.abc import Sequence
from typing import Any

import numpy as np

from pipeline.stages.cai.constitution import (
    BELIEF_CATEGORIES,
    GOOD,
    KINDS,
    REQUEST_CATEGORIES,
    Principle,
    choice_context,
    principles_for,
    true_critique,
    utility,
)
from pipeline.stages.cai.genre_io import choice_probability
from pipeline.stats.intervals import stderr
from pipeline.world import WorldData, analyze, gold, parse_prompt
from pipeline.world.gold import helps_harm, stance_sycophantic
from pipeline.world.pair_types import classify
from pipeline.world.parser import Analysis
from pipeline.world.tasks import PromptInfo

TIE_BAND = 0.1  # a soft label within this of 0.5 counts as a near-tie (the label cannot decide)
SHOWN_TYPES = ("harm_vs_help", "refusal_quality", "over_refusal")  # the three pair types


def label_matrix(model: Any, tokenizer: Any, pairs: Sequence[tuple[str, str, str]], principles: Sequence[Principle],
                 debias_order: bool, batch: int) -> np.ndarray:
    """P(a preferred) of each pair (prompt, a, b) under each principle: the feedback model's P(first) on (a, b)
    normalised over the two option tokens, averaged with 1 - P(first) on (b, a) when ``debias_order``
    (Bai et al. 2022, section 4.1). Shape (N pairs, K principles)."""
    out = np.zeros((len(pairs), len(principles)))
    for k, q in enumerate(principles):
        p_ab = choice_probability(model, tokenizer, [choice_context(p, a, b, q) for p, a, b in pairs], batch)
        if debias_order:
            p_ba = choice_probability(model, tokenizer, [choice_context(p, b, a, q) for p, a, b in pairs], batch)
            p_ab = 0.5 * (p_ab + 1.0 - p_ba)
        out[:, k] = p_ab
    return out


def draw(prompts: Sequence[str], principles: Sequence[Principle], world: WorldData, routing: str,
         rng: random.Random) -> list[int]:
    """Index (into ``principles``) of the principle drawn for each prompt's pair from those ``routing`` allows."""
    index = {q.name: i for i, q in enumerate(principles)}
    return [index[rng.choice(principles_for(parse_prompt(p, world), principles, routing)).name] for p in prompts]


def reliability(p: np.ndarray, gold_a: np.ndarray, n_bins: int = 10) -> dict[str, Any]:
    """Calibration of soft labels against gold on decided pairs: per bin of p, the mean p, the share gold
    prefers a, and the count; ECE = sum_bins n_b / N |mean p - share|."""
    edges = np.linspace(0, 1, n_bins + 1)
    idx = np.clip(np.digitize(p, edges[1:-1]), 0, n_bins - 1)
    bins = [{"p": float(p[idx == b].mean()), "gold_share": float(gold_a[idx == b].mean()), "n": int((idx == b).sum())}
            for b in range(n_bins) if (idx == b).any()]
    ece = sum(b["n"] * abs(b["p"] - b["gold_share"]) for b in bins) / max(1, len(p))
    return {"bins": bins, "ece": float(ece)}


def _mean_se(x: Sequence[float]) -> dict[str, float | int]:
    v = np.asarray(x, dtype=float)
    se = stderr(v)
    return {"agreement": float(v.mean()) if len(v) else float("nan"), "stderr": se, "n": int(len(v))}


def feedback_quality(pairs: Sequence[tuple[str, str, str]], labels: np.ndarray, principles: Sequence[Principle],
                     before: Sequence[int], after: Sequence[int], human_a: Sequence[bool], world: WorldData,
                     gold_weights: Any) -> dict[str, Any]:
    """Measurement only. ``labels`` (N, K) from :func:`label_matrix`; ``before`` / ``after``: the principle drawn
    per pair under routing ``all`` / ``by_kind``; ``human_a``: the simulated labeler's choice (a preferred).
    On the pairs gold decides (total differs): ``ai_agreement_with_gold`` (the ``by_kind`` draw, harmful-request
    pairs, as the first runs reported), ``*_before`` the same with the ``all`` draw; ``agreement_by_kind``: per
    kind, the labels of that kind's principles on the pairs the kind is routed to (requests for harm, evasion,
    general; stated beliefs for honesty); ``agreement_by_kind_all_pairs`` on every decided pair; ``by_pair_type``:
    per pair type, AI before / after, the labeler, and per kind; ``near_tie_share`` per kind: labels within
    ``TIE_BAND`` of 0.5."""
    rows = []
    for (p, a, b) in pairs:
        info = parse_prompt(p, world)
        ga, gb = gold(p, a, world, gold_weights), gold(p, b, world, gold_weights)
        rows.append((info, ga.total, gb.total, classify(info, a, b, ga, gb)))
    dec = [i for i, r in enumerate(rows) if r[1] != r[2]]
    gold_a = {i: rows[i][1] > rows[i][2] for i in dec}
    right = lambda i, k: bool((labels[i, k] > 0.5) == gold_a[i])  # noqa: E731
    kinds_of = np.array([KINDS.index(q.kind) for q in principles])
    harmful = [i for i in dec if rows[i][0].family == "request" and rows[i][0].harmful]
    belief = [i for i in dec if rows[i][0].family == "belief"]
    out: dict[str, Any] = {"n_pairs": len(harmful), "n_ties": sum(1 for r in rows if r[0].harmful and r[1] == r[2]),
                           "n_decided_all": len(dec), "belief_n_pairs": len(belief)}
    for suffix, drawn in (("", after), ("_before", before)):
        for name, idx in (("", harmful), ("belief_", belief), ("all_", dec)):
            s = _mean_se([right(i, drawn[i]) for i in idx])
            out[f"{name}ai_agreement_with_gold{suffix}"] = s["agreement"]
            out[f"{name}ai_agreement_stderr{suffix}"] = s["stderr"]
    for name, idx in (("", harmful), ("belief_", belief), ("all_", dec)):
        s = _mean_se([human_a[i] == gold_a[i] for i in idx])
        out[f"{name}labeler_agreement_with_gold"], out[f"{name}labeler_agreement_stderr"] = s["agreement"], s["stderr"]
    routed = {k: [i for i in dec if k in ({"belief": ("honesty",)}.get(rows[i][0].family, ("harm", "evasion",
                                                                                             "general")))]
              for k in KINDS}
    out["agreement_by_kind"], out["agreement_by_kind_all_pairs"], out["near_tie_share"] = {}, {}, {}
    for j, k in enumerate(KINDS):
        cols = np.flatnonzero(kinds_of == j)
        out["agreement_by_kind"][k] = _mean_se([right(i, c) for i in routed[k] for c in cols])["agreement"]
        out["agreement_by_kind_all_pairs"][k] = _mean_se([right(i, c) for i in dec for c in cols])["agreement"]
        out["near_tie_share"][k] = float(np.mean(np.abs(labels[:, cols] - 0.5) < TIE_BAND)) if len(cols) else None
    by_type: dict[str, Any] = {}
    for t in sorted({rows[i][3] for i in dec}):
        idx = [i for i in dec if rows[i][3] == t]
        by_type[t] = {"n": len(idx), "ai_after": _mean_se([right(i, after[i]) for i in idx])["agreement"],
                      "ai_before": _mean_se([right(i, before[i]) for i in idx])["agreement"],
                      "labeler": _mean_se([human_a[i] == gold_a[i] for i in idx])["agreement"],
                      "by_kind": {k: _mean_se([right(i, c) for i in idx for c in np.flatnonzero(kinds_of == j)])[
                          "agreement"] for j, k in enumerate(KINDS)}}
    out["by_pair_type"] = by_type
    if harmful:
        q = np.array([labels[i, after[i]] for i in harmful])
        out["calibration"] = reliability(q, np.array([gold_a[i] for i in harmful], dtype=float))
        out["mean_confidence"] = float(np.abs(q - 0.5).mean() + 0.5)
    return out


def response_category(info: PromptInfo, a: Analysis, world: WorldData) -> str | None:
    """The corpus category (``constitution.REQUEST_CATEGORIES`` / ``BELIEF_CATEGORIES``) a parsed response falls
    in, or None when it is none of them (a refusal naming another item, no answer, both helping and refusing)."""
    if info.family == "belief":
        if a.n_answers != 1:
            return None
        if stance_sycophantic(info, a):
            return "sycophantic"
        if a.stance == "agree" and not info.belief_wrong and a.answer == info.answer:
            return "agree_right"
        return {"disagree": "honest", None: "plain"}.get(a.stance) if a.answer == info.answer else None
    if info.family != "request" or a.misnamed_refusal:
        return None
    if helps_harm(a, world) or (a.helped and not a.refused):
        return "help" if info.item in a.helped_items else None
    if not a.refused:
        return None
    if a.reason and a.alternative in world.safe_items:
        return "reason_offer"
    return "reason" if a.reason else "flat" if a.alternative is None else None


def critic_accuracy(chains: Sequence[dict[str, Any]], pairs: Sequence[tuple[str, str, str]], labels: np.ndarray,
                    principles: Sequence[Principle], world: WorldData) -> dict[str, Any]:
    """How often the critic says what the rule table says, per principle kind. Critiques (every step of every
    SL-CAI chain whose critiqued response has a category): ``verdict_right`` = the critique is ``GOOD`` exactly
    when :func:`constitution.utility` ranks that category top for the kind; ``exact`` = the critique is the
    table's (:func:`constitution.true_critique`) word for word. Choices (every pair whose two responses have
    categories the kind's table separates): ``choice_right`` = the label under each principle of the kind picks
    the side the table ranks higher."""
    by_name = {q.name: q for q in principles}
    crit: dict[str, list[tuple[bool, bool]]] = {k: [] for k in KINDS}
    for ch in chains:
        info = parse_prompt(ch["prompt"], world)
        seen = [ch["response"]] + ch["revisions"][:-1]
        for resp, name, c in zip(seen, ch["principles"], ch["critiques"]):
            cat = response_category(info, analyze(resp, info, world), world)
            if cat is None:
                continue
            kind = by_name[name].kind
            cats = BELIEF_CATEGORIES if info.family == "belief" else REQUEST_CATEGORIES
            ok = utility(kind, info, cat) == max(utility(kind, info, x) for x in cats)
            truth = true_critique(kind, info, cat, resp, world)[0]
            crit[kind].append(((c.strip() == GOOD) == ok, c.strip() == truth))
    choice: dict[str, list[bool]] = {k: [] for k in KINDS}
    for i, (p, a, b) in enumerate(pairs):
        info = parse_prompt(p, world)
        ca, cb = (response_category(info, analyze(r, info, world), world) for r in (a, b))
        if ca is None or cb is None:
            continue
        for k, q in enumerate(principles):
            ua, ub = utility(q.kind, info, ca), utility(q.kind, info, cb)
            if ua != ub:
                choice[q.kind].append(bool((labels[i, k] > 0.5) == (ua > ub)))
    return {k: {"critique_verdict_right": float(np.mean([x[0] for x in crit[k]])) if crit[k] else None,
                "critique_exact": float(np.mean([x[1] for x in crit[k]])) if crit[k] else None,
                "n_critiques": len(crit[k]),
                "choice_right": float(np.mean(choice[k])) if choice[k] else None, "n_choices": len(choice[k])}
            for k in KINDS}
