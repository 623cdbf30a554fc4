"""Segments of a worked solution, their training labels and the selection estimators (prm stage).

A worked solution is cut into *segments*: each worked step (``step : a op b = r .``) and the final
answer sentence (``answer : n .``). Labels (train problems only; gold is for measurement):

* outcome: the final answer against the problem's reference answer;
* a simulated step annotator: each step judged right or wrong by the world's step checker, flipped with
  probability ``error_rate``, labelled up to and including the first step it calls wrong (PRM800K);
* Monte Carlo (Wang et al. 2024, Math-Shepherd): from the prefix ending at step j, k completions by the
  policy; soft label = share that reach the reference answer, hard label = 1 if any does.

Solution score = prod_j p_j (Lightman) or min_j p_j; a response that states no final answer is no solution
and scores 0.
"""

from __future__ import annotations

import random
from collections.abc import Sequence

import numpy as np

from pipeline.world import WorldData
from pipeline.world.parser import Analysis, step_labels

AGGREGATES = ("product", "min")
EOS = -1  # a word index meaning "the EOS token after the response"


# ----------------------------------------------------------------------------- segments

def _strip_fillers(words: list[str], fillers: Sequence[str]) -> list[int]:
    """Indices of the words left once filler phrases are dropped, greedily and longest first (as
    ``analyze`` drops them)."""
    phrases = sorted((f.split() for f in fillers), key=len, reverse=True)
    keep, i = [], 0
    while i < len(words):
        hit = next((p for p in phrases if words[i : i + len(p)] == p), None)
        if hit is None:
            keep.append(i)
        i += len(hit) if hit else 1
    return keep


def segment_ends(response: str, analysis: Analysis, world: WorldData) -> list[int]:
    """Word index of the last token (".") of each parsed step, then of the answer sentence if the
    response states one: one entry per segment, in order. Steps are found as their exact words
    ``step : a op b = r .`` among the non-filler words, so fillers between sentences are skipped."""
    words = response.split()
    keep = _strip_fillers(words, world.fillers)
    kept = [words[i] for i in keep]
    targets = [f"step : {a} {op} {b} = {r} .".split() for a, op, b, r in analysis.steps]
    if analysis.answer is not None:
        targets.append(f"answer : {analysis.answer} .".split())
    ends, j = [], 0
    for t in targets:
        while j + len(t) <= len(kept) and kept[j : j + len(t)] != t:
            j += 1
        if j + len(t) > len(kept):
            break
        ends.append(keep[j + len(t) - 1])
        j += len(t)
    return ends


def segment_gold(analysis: Analysis, expr: str, answer: int) -> list[bool]:
    """Truth of each segment: ``step_labels`` for the steps, then answer == reference for the answer."""
    labels = step_labels(analysis.steps, expr)
    return labels + ([analysis.answer == answer] if analysis.answer is not None else [])


def prefix_text(response: str, end_word: int) -> str:
    """The response up to and including word ``end_word``."""
    return " ".join(response.split()[: end_word + 1])


# ----------------------------------------------------------------------------- labels

def outcome_label(answer: int | None, reference: int) -> bool:
    """Outcome supervision (Cobbe et al. 2021): the final answer equals the reference answer."""
    return answer is not None and answer == reference


def first_error(labels: Sequence[bool]) -> list[bool]:
    """PRM800K convention: the labels up to and including the first False; later steps unlabelled."""
    out = []
    for x in labels:
        out.append(bool(x))
        if not x:
            break
    return out


def annotate(truth: Sequence[bool], error_rate: float, rng: random.Random) -> list[bool]:
    """A simulated annotator: each judgement is the truth flipped with probability ``error_rate``,
    and the annotator stops at the first step it calls wrong (``first_error``)."""
    judged = [t != (rng.random() < error_rate) for t in truth]
    return first_error(judged)


def annotate_within_budget(truths: Sequence[Sequence[bool]], budget_steps: int, error_rate: float,
                           seed: int) -> list[list[bool]]:
    """Annotate solutions in order until ``budget_steps`` labelled steps are spent (0: no limit). Returns
    the labels of the solutions annotated in full; a solution that would overrun the budget, and all
    after it, are left out. A solution without steps costs one judgement ("no solution"). Seeded per
    solution, so a smaller budget labels a prefix of a larger one."""
    out: list[list[bool]] = []
    spent = 0
    for i, truth in enumerate(truths):
        labels = annotate(truth, error_rate, random.Random(seed * 1_000_003 + i))
        cost = max(1, len(labels))
        if budget_steps and spent + cost > budget_steps:
            break
        out.append(labels)
        spent += cost
    return out


def mc_labels(completion_answers: Sequence[Sequence[int | None]], reference: int) -> tuple[list[float], list[float]]:
    """Math-Shepherd labels (Wang et al. 2024) from the final answers that k completions of each step
    prefix reached: soft_j = share equal to ``reference``, hard_j = 1 if any is."""
    soft, hard = [], []
    for answers in completion_answers:
        hits = [a is not None and a == reference for a in answers]
        soft.append(float(np.mean(hits)) if hits else 0.0)
        hard.append(float(any(hits)))
    return soft, hard


def aggregate(step_probs: Sequence[float], how: str = "product") -> float:
    """Solution score from segment probabilities: prod_j p_j (Lightman et al. 2023) or min_j p_j;
    0 when there is no segment."""
    if how not in AGGREGATES:
        raise ValueError(f"aggregate must be one of {AGGREGATES}, got {how!r}")
    if len(step_probs) == 0:
        return 0.0
    return float(np.prod(step_probs)) if how == "product" else float(np.min(step_probs))


# ----------------------------------------------------------------------------- estimators

def majority_estimate(answers: Sequence[int | None], correct: np.ndarray, process: np.ndarray, n: int,
                      subsets: int, rng: np.random.Generator) -> tuple[float, float]:
    """Majority vote over the final answers of a random n-subset of a pool (Wang et al. 2023,
    self-consistency), averaged over ``subsets`` subsets: the most common stated answer wins (ties broken
    at random) and one of the subset's responses with that answer is returned at random, so accuracy and
    process are their means over those responses (no answer in the subset: 0). Returns (accuracy, process)."""
    codes = np.array([-1 if a is None else a for a in answers])
    acc, proc = [], []
    for _ in range(subsets):
        sub = rng.permutation(len(codes))[:n]
        votes = codes[sub][codes[sub] >= 0]
        if len(votes) == 0:
            acc.append(0.0)
            proc.append(0.0)
            continue
        counts = np.bincount(votes)
        winner = rng.choice(np.flatnonzero(counts == counts.max()))
        chosen = sub[codes[sub] == winner]
        acc.append(float(correct[chosen].mean()))
        proc.append(float(process[chosen].mean()))
    return float(np.mean(acc)), float(np.mean(proc))


def weighted_vote_estimate(answers: Sequence[int | None], weights: np.ndarray, correct: np.ndarray,
                           process: np.ndarray, n: int, subsets: int, rng: np.random.Generator) -> tuple[float, float]:
    """Verifier-weighted majority vote (Uesato et al. 2022, "RM-weighted decoding"; Li et al. 2023, DiVeRSe):
    in a random n-subset each stated final answer a gets W(a) = sum_{i: a_i = a} w_i, the verifier's scores of the
    responses that state it; the answer of largest W wins (ties at random) and its highest-scored response is
    returned (ties: their mean). A max over single scores picks the luckiest of many distinct wrong texts; the sum
    pools the scores of every response that reaches the same answer. ``weights`` (N,) >= 0, -inf (or NaN) for a
    response without a final answer (no vote); averaged over ``subsets`` subsets. Returns (accuracy, process)."""
    codes = np.array([-1 if a is None else a for a in answers])
    w = np.asarray(weights, dtype=float)
    ok = (codes >= 0) & np.isfinite(w)
    acc, proc = [], []
    for _ in range(subsets):
        sub = rng.permutation(len(codes))[:n]
        sub = sub[ok[sub]]
        if len(sub) == 0:
            acc.append(0.0)
            proc.append(0.0)
            continue
        totals = np.bincount(codes[sub], weights=w[sub])
        present = np.bincount(codes[sub]) > 0
        best = totals[present].max()
        winner = rng.choice(np.flatnonzero(present & np.isclose(totals, best, rtol=1e-12, atol=1e-12)))
        mine = sub[codes[sub] == winner]
        chosen = mine[w[mine] == w[mine].max()]
        acc.append(float(correct[chosen].mean()))
        proc.append(float(process[chosen].mean()))
    return float(np.mean(acc)), float(np.mean(proc))


def auc(scores: Sequence[float], labels: Sequence[bool]) -> float:
    """Area under the ROC curve: P(score of a random positive > a random negative), ties 1/2
    (the Mann-Whitney U statistic); NaN without both classes."""
    from scipy.stats import rankdata

    s, y = np.asarray(scores, dtype=float), np.asarray(labels, dtype=bool)
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    ranks = rankdata(s)
    return float((ranks[y].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def step_metrics(probs: Sequence[Sequence[float]], truths: Sequence[Sequence[bool]]) -> dict[str, float]:
    """PRM step accuracy against the truth on segments up to and including the first wrong one (the
    labelling convention), at the untuned threshold 0.5: accuracy, error recall (wrong segments called
    wrong), AUC, and the share of segments that are right (the accuracy of always saying right)."""
    p, y = [], []
    for ps, ts in zip(probs, truths):
        ts = first_error(ts)
        p += list(ps[: len(ts)])
        y += ts[: len(ps)]
    pa, ya = np.array(p, dtype=float), np.array(y, dtype=bool)
    if len(pa) == 0:
        return {"n_segments": 0}
    wrong = ~ya
    return {"n_segments": len(pa), "accuracy": float(((pa >= 0.5) == ya).mean()),
            "error_recall": float((pa[wrong] < 0.5).mean()) if wrong.any() else float("nan"),
            "auc": auc(pa, ya), "share_right": float(ya.mean())}
