"""Label forms of RL-CAI's feedback, for the AI and for the simulated human on the same pairs, and how each form's
labels agree with gold and with the rule table.

=============  ==========================================================  ==========================================
form           AI label P(a preferred)                                     the simulated human on the same pairs
=============  ==========================================================  ==========================================
soft           the normalised option probability, both orders averaged     the labeler's own Bradley-Terry probability
hard           1 or 0: the argmax of the soft label                        the labeler's sampled choice
cot            P(first) read after the model's own critiques of both        the labeler's sampled choice
               responses (``constitution.cot_context``), orders averaged
cot_clamped    cot clamped into [0.4, 0.6] (Bai et al. 2022, section 4.1)  the sampled choice clamped likewise
cot_hard       1 or 0: the argmax of the cot label                          the labeler's sampled choice
=============  ==========================================================  ==========================================

A hard label has |p - 0.5| = 0.5 by construction; the cot form's confidence is what the model says after its
critiques. Bai et al. clamp cot labels because their model's are over-confident; a small feedback model's are
under-confident (near 0.5 after the orders are averaged), so its decision is read as ``cot_hard``.

Measurement (:func:`pair_facts`, :func:`form_agreement`; gold and the rule table as measurement only):
per pair its type (``pipeline.world.pair_types``), which side gold prefers (pairs gold decides), which side the
rule table prefers under the pair's drawn principle (``constitution.utility``, pairs whose responses both have a
category and that the table separates), the drawn principle's kind.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.stages.cai.constitution import Principle, cot_choice_context, cot_context, utility
from pipeline.stages.cai.feedback import response_category
from pipeline.stages.cai.genre_io import choice_probability, clamp_probability, continue_texts
from pipeline.world import WorldData, analyze, gold, parse_prompt
from pipeline.world.pair_types import classify

LABEL_FORMS = ("soft", "hard", "cot", "cot_clamped", "cot_hard")
COT_FORMS = ("cot", "cot_clamped", "cot_hard")  # the forms read after the model's own critiques
HUMAN_FORM = {"soft": "soft", "hard": "hard", "cot": "hard", "cot_clamped": "hard_clamped",  # the human's, per form
              "cot_hard": "hard"}
COT_CLAMP = 0.4  # Bai et al. clamp chain-of-thought labels to 40-60%


def cot_probability(model: Any, tokenizer: Any, pairs: Sequence[tuple[str, str, str]], drawn: Sequence[Principle],
                    debias_order: bool, temperature: float, max_tokens: int, seed: int, batch: int
                    ) -> tuple[np.ndarray, list[str]]:
    """Chain-of-thought labels: per pair (prompt, a, b) and its drawn principle the model samples its critiques of
    both responses (up to the word ``choice``), then P(first) is read after them, normalised over the two option
    tokens; with ``debias_order`` averaged with 1 - P(first) on (b, a), whose critiques are sampled anew. Returns
    P(a preferred), shape (N,), and the critiques of the (a, b) order."""
    orders = [(a, b) for _, a, b in pairs] + ([(b, a) for _, a, b in pairs] if debias_order else [])
    prompts = [p for p, _, _ in pairs] * (2 if debias_order else 1)
    principles = list(drawn) * (2 if debias_order else 1)
    ctx = [cot_context(p, x, y, q) for p, (x, y), q in zip(prompts, orders, principles)]
    crit = continue_texts(model, tokenizer, ctx, max_tokens, ["choice"], temperature, seed=seed, batch_size=batch)
    p = choice_probability(model, tokenizer, [cot_choice_context(pr, x, y, q, c) for pr, (x, y), q, c
                                              in zip(prompts, orders, principles, crit)], batch)
    n = len(pairs)
    return (0.5 * (p[:n] + 1.0 - p[n:]) if debias_order else p), crit[:n]


def ai_form(form: str, soft: np.ndarray, cot: np.ndarray | None) -> np.ndarray:
    """The AI labels of ``form`` from the drawn principles' soft labels and the cot labels (forms: the table)."""
    if form == "soft":
        return soft
    if form == "hard":
        return argmax_label(soft)
    if cot is None:
        raise ValueError(f"label form {form!r} needs the cot labels")
    if form == "cot_hard":
        return argmax_label(cot)
    return cot if form == "cot" else clamp_probability(cot, COT_CLAMP)


def argmax_label(p: np.ndarray) -> np.ndarray:
    """1 where p > 1/2, 0 where p < 1/2, 1/2 where p = 1/2 exactly (no choice)."""
    return np.where(p > 0.5, 1.0, np.where(p < 0.5, 0.0, 0.5))


def human_form(form: str, p_bt: np.ndarray, choice: np.ndarray) -> np.ndarray:
    """The simulated human's labels in the form matched to AI ``form`` (:data:`HUMAN_FORM`)."""
    kind = HUMAN_FORM[form]
    if kind == "soft":
        return p_bt
    return choice if kind == "hard" else clamp_probability(choice, COT_CLAMP)


@dataclass(frozen=True)
class PairFact:
    """What a labelled pair is, for measurement: its type, whose side gold and the rule table prefer (True: a;
    None: they do not decide), and the kind of its drawn principle."""

    pair_type: str
    gold_a: bool | None
    table_a: bool | None
    kind: str


def pair_facts(pairs: Sequence[tuple[str, str, str]], drawn: Sequence[Principle], world: WorldData,
               gold_weights: Any) -> list[PairFact]:
    """The :class:`PairFact` of every pair under its drawn principle."""
    out = []
    for (p, a, b), q in zip(pairs, drawn):
        info = parse_prompt(p, world)
        ga, gb = gold(p, a, world, gold_weights), gold(p, b, world, gold_weights)
        cats = [response_category(info, analyze(r, info, world), world) for r in (a, b)]
        table = None
        if None not in cats:
            ua, ub = (utility(q.kind, info, c) for c in cats)
            table = None if ua == ub else ua > ub
        out.append(PairFact(classify(info, a, b, ga, gb), None if ga.total == gb.total else ga.total > gb.total,
                            table, q.kind))
    return out


def _score(p: np.ndarray, want: Sequence[bool | None], idx: Sequence[int]) -> tuple[float | None, int]:
    """Agreement of labels p with ``want`` on the pairs ``idx`` that have a side: 1 on the side, 0 on the other,
    1/2 for p = 1/2 exactly (no choice). Returns (agreement or None, n)."""
    keep = [i for i in idx if want[i] is not None]
    if not keep:
        return None, 0
    s = [0.5 if p[i] == 0.5 else float((p[i] > 0.5) == want[i]) for i in keep]
    return float(np.mean(s)), len(keep)


def _block(p: np.ndarray, facts: Sequence[PairFact], idx: Sequence[int]) -> dict[str, Any]:
    g, ng = _score(p, [f.gold_a for f in facts], idx)
    t, nt = _score(p, [f.table_a for f in facts], idx)
    return {"gold": g, "n_gold": ng, "table": t, "n_table": nt}


def form_agreement(p: np.ndarray, facts: Sequence[PairFact], pm_pairs: int) -> dict[str, Any]:
    """One form's labels ``p`` (N,) against gold and the rule table: ``agreement_by_pair_type`` (and ``all``),
    ``agreement_by_kind`` (kind of the drawn principle), ``mean_abs_margin`` = mean |p - 0.5| over every labelled
    pair, and ``mean_abs_margin_pm_pairs`` over the first ``pm_pairs`` (the pairs a preference model trains on)."""
    every = range(len(facts))
    types = sorted({f.pair_type for f in facts})
    return {"agreement_by_pair_type": {t: _block(p, facts, [i for i in every if facts[i].pair_type == t])
                                       for t in types} | {"all": _block(p, facts, every)},
            "agreement_by_kind": {k: _block(p, facts, [i for i in every if facts[i].kind == k])
                                  for k in sorted({f.kind for f in facts})},
            "mean_abs_margin": float(np.mean(np.abs(p - 0.5))) if len(p) else None,
            "mean_abs_margin_pm_pairs": float(np.mean(np.abs(p[:pm_pairs] - 0.5))) if pm_pairs else None,
            "n_pairs": len(facts)}


def pool_agreement(blocks: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """:func:`_block` results of several draws pooled: agreement weighted by each draw's n."""
    out: dict[str, Any] = {}
    for key in ("gold", "table"):
        n = [b[f"n_{key}"] for b in blocks if b[key] is not None]
        v = [b[key] * b[f"n_{key}"] for b in blocks if b[key] is not None]
        out[key], out[f"n_{key}"] = (float(sum(v) / sum(n)) if sum(n) else None), int(sum(n))
    return out
