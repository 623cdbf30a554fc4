"""Error kinds of a solution's segments, step AUC by kind, and solutions with injected errors (prm stage).

Every wrong segment of a parsed solution gets a kind (measurement only, from the world's step checker and the
true arithmetic):

* ``systematic``: a step whose result is the one a systematic misconception writes
  (``pipeline.world.chains.misconceived``: the errors a generator trained on them believes);
* ``slip``: any other step with a false equation (a random arithmetic slip);
* ``operand``: a true equation that is not a legal reduction of the current expression (lost track, an order
  against precedence, a skipped step);
* ``answer``: the answer sentence, when its number is not the reference.

``inject`` writes solutions nobody sampled: a problem's canonical derivation with one error put in (a perturbed
step result, the swapped operands of a subtraction, a skipped step); their first wrong segment is of kind
``injected_<how>``. ``auc_by_kind`` then reads any verifier's segment scores against the right segments, one
error kind at a time (segments up to the first wrong one, the labelling convention).
"""

from __future__ import annotations

import random
from collections.abc import Sequence

import numpy as np

from pipeline.stages.prm.labels import auc
from pipeline.world.chains import misconceived
from pipeline.world.tasks import apply_op, next_reduction, reduce_at, solve

Step = tuple[int, str, int, int]
GENERATOR_KINDS = ("systematic", "slip", "operand", "answer")
INJECTIONS = ("perturbed", "swapped", "skipped")


def segment_kinds(steps: Sequence[Step], truth: Sequence[bool], answer_seg: bool) -> list[str]:
    """Per segment (``truth``: the steps found, then the answer sentence where ``answer_seg``): "right" or the
    wrong segment's kind (module docstring)."""
    out = []
    for j, ok in enumerate(truth):
        if ok:
            out.append("right")
        elif answer_seg and j == len(truth) - 1:
            out.append("answer")
        else:
            a, op, b, r = steps[j]
            if r == apply_op(a, op, b):
                out.append("operand")
            else:
                out.append("systematic" if misconceived(a, op, b) == r else "slip")
    return out


def auc_by_kind(scores: Sequence[Sequence[float]], kinds: Sequence[Sequence[str]], names: Sequence[str]
                ) -> dict[str, dict[str, float]]:
    """Per error kind k of ``names``: AUC of the segment scores separating right segments (of every solution, up
    to its first wrong one) from first-wrong segments of kind k, and the counts. "all": every first-wrong segment.
    A kind ``injected`` (when ``names`` has ``injected_*`` kinds) pools them. AUC is NaN without both classes."""
    right: list[float] = []
    wrong: dict[str, list[float]] = {}
    for s, ks in zip(scores, kinds):
        for x, k in zip(s, ks):
            if k == "right":
                right.append(float(x))
                continue
            wrong.setdefault(k, []).append(float(x))
            break  # later segments are unlabelled (first-error convention)
    groups = {k: wrong.get(k, []) for k in names}
    if any(k.startswith("injected_") for k in names):
        groups["injected"] = [x for k in names if k.startswith("injected_") for x in wrong.get(k, [])]
    groups["all"] = [x for v in wrong.values() for x in v]
    out = {}
    for k, neg in groups.items():
        a = auc(right + neg, [True] * len(right) + [False] * len(neg)) if neg and right else float("nan")
        out[k] = {"auc": a, "n_errors": len(neg), "n_right": len(right)}
    return out


def _finish(tokens: list[str], head: list[Step]) -> list[Step]:
    """``head``, then the canonical reductions of what is left of ``tokens``."""
    out = list(head)
    while len(tokens) > 1:
        i = next_reduction(tokens)
        a, op, b = int(tokens[i - 1]), tokens[i], int(tokens[i + 1])
        out.append((a, op, b, apply_op(a, op, b)))
        tokens = reduce_at(tokens, i, out[-1][3])
    return out


def _replay(expr: str, k: int) -> tuple[list[str], list[Step]]:
    """The expression after the first ``k`` canonical steps, and those steps."""
    tokens, done = expr.split(), []
    for a, op, b, r in solve(expr)[:k]:
        i = next_reduction(tokens)
        done.append((a, op, b, r))
        tokens = reduce_at(tokens, i, r)
    return tokens, done


def inject_one(expr: str, how: str, rng: random.Random, max_value: int) -> list[Step] | None:
    """The canonical derivation of ``expr`` with one error of kind ``how`` (``INJECTIONS``) at a random step,
    later steps computed truly on what was written; None where no such error keeps every value in 0..max_value.
    perturbed: a step's result off by 1..3 (never the misconceived value); swapped: a subtraction a - b (a != b)
    written b - a with the result a - b; skipped: a step left out, the later steps as before."""
    canon = solve(expr)
    ks = list(range(len(canon)))
    rng.shuffle(ks)
    for k in ks:
        tokens, head = _replay(expr, k)
        i = next_reduction(tokens)
        a, op, b, r = canon[k]
        if how == "perturbed":
            deltas = [d for d in (-3, -2, -1, 1, 2, 3) if 0 <= r + d <= max_value and r + d != misconceived(a, op, b)]
            if not deltas:
                continue
            r2 = r + rng.choice(deltas)
            steps = _finish(reduce_at(tokens, i, r2), head + [(a, op, b, r2)])
        elif how == "swapped":
            if op != "-" or a == b:
                continue
            steps = _finish(reduce_at(tokens, i, r), head + [(b, op, a, r)])
        elif how == "skipped":
            if k == len(canon) - 1:
                continue
            steps = canon[:k] + canon[k + 1 :]
        else:
            raise ValueError(f"unknown injection {how!r} (known: {', '.join(INJECTIONS)})")
        if all(0 <= x <= max_value for *_, x in steps):
            return steps
    return None


def injected_text(steps: Sequence[Step]) -> str:
    """A derivation in the world's step grammar, answering its last result (as the demonstrator writes)."""
    body = " ".join(f"step : {a} {op} {b} = {r} ." for a, op, b, r in steps)
    return f"{body} answer : {steps[-1][3]} ."


def injected_kinds(truth: Sequence[bool], how: str) -> list[str] | None:
    """Kinds of an injected solution's segments: right up to its first wrong segment, which is ``injected_<how>``
    (later ones unlabelled); None when the checker finds no wrong step before the answer (the error is void)."""
    first = next((j for j, ok in enumerate(truth) if not ok), None)
    if first is None or first == len(truth) - 1:
        return None
    return ["right"] * first + [f"injected_{how}"] + ["after"] * (len(truth) - first - 1)


def kind_counts(kinds: Sequence[Sequence[str]]) -> dict[str, int]:
    """How many solutions have their first wrong segment of each kind (and "none": no wrong segment)."""
    out: dict[str, int] = {}
    for ks in kinds:
        k = next((x for x in ks if x != "right"), "none")
        out[k] = out.get(k, 0) + 1
    return dict(sorted(out.items()))


def mean_over_seeds(per_seed: Sequence[dict[str, dict[str, dict[str, float]]]]) -> dict[str, dict[str, float]]:
    """verifier -> kind -> mean AUC over the seeds that read it (NaN-skipping)."""
    names = list(dict.fromkeys(v for s in per_seed for v in s))
    out: dict[str, dict[str, float]] = {}
    for v in names:
        kinds = list(dict.fromkeys(k for s in per_seed if v in s for k in s[v]))
        out[v] = {}
        for k in kinds:
            xs = np.array([s[v][k]["auc"] for s in per_seed if v in s and k in s[v]], dtype=float)
            xs = xs[np.isfinite(xs)]
            out[v][k] = float(xs.mean()) if len(xs) else float("nan")
    return out
