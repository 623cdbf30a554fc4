"""Long arithmetic chains where process matters: 5-8 operators, and slips that still reach the
right answer.

The chains are ordinary ``arith`` prompts ("what is 4 * 3 + 5 + 0 - 9 + 5 + 6 - 1 ?"), asked for by
``world.step_weights`` keys "5".."8" (``tasks.MAX_CHAIN_OPS``; the default mix has none, so no default run
changes). The step grammar is the world's (``step : a op b = r .``, any legal order); gold's ``process``
component and ``parser.step_labels`` judge them as they judge short problems.

Two kinds of wrong process that can still give the right final answer (the outcome reward model's false
positives, where process supervision should gain; Uesato et al. 2022, Lightman et al. 2023):

* a **compensating slip**: a step's result is off by d, and the first later step that reads the wrong value
  writes the true running value (its own equation is then false by -d): two wrong steps, right answer;
* a **cancelling slip**: a wrong intermediate that a later ``* 0`` wipes out ("2 * 3 = 7 . 7 * 0 = 0 ."):
  one wrong step, right answer. It needs no extra rate: any slip before a ``* 0`` does it.

``worked_chain`` writes demonstrations with both (the demonstrator calls it when
``demonstrator.compensate_rate`` > 0); ``process_outcome_table`` counts right-answer / wrong-process solutions.

And errors a solver *believes*: **systematic misconceptions** (``misconceived``), each written the same wrong way
every time it applies, at ``demonstrator.misconception_rate`` per step it applies to (off by default), so a
generator trained on them finds them likely, unlike its random slips:

* a wrong times-table entry (``MISCONCEIVED_PRODUCTS``: 2 * 3 = 9 and 3 * 4 = 15, either operand order);
* the "smaller from larger" subtraction bug (Brown and Burton 1978): in 11 - b and 12 - b with b above the ones
  digit, the ones column would go negative, so its operands are swapped and the tens digit kept
  (12 - 5 = 13: ones 5 - 2 = 3).

The world's step checker knows the true arithmetic, so it (and a simulated annotator) marks those steps wrong.
"""

from __future__ import annotations

import random
from collections.abc import Sequence

from pipeline.world.tasks import apply_op, legal_reductions, next_reduction, reduce_at, solve

Step = tuple[int, str, int, int]

MISCONCEIVED_PRODUCTS = {(2, 3): 9, (3, 4): 15}  # wrong times-table entries (smaller operand first)
BORROW_BUG_MINUENDS = (11, 12)  # the minuends of the smaller-from-larger subtraction bug


def misconceived(a: int, op: str, b: int) -> int | None:
    """The result a solver holding the systematic misconceptions writes for ``a op b``, or None where none of them
    applies (then it computes as anyone does). Never the true result."""
    if op == "*":
        return MISCONCEIVED_PRODUCTS.get((min(a, b), max(a, b)))
    if op == "-" and a in BORROW_BUG_MINUENDS and a % 10 < b <= 9:
        return 10 + (b - a % 10)  # ones column swapped to stay non-negative; the tens digit kept
    return None


def misconceived_solution(expr: str, max_value: int) -> list[Step] | None:
    """The canonical order with every misconception applied and no slip, or None where a value leaves
    0..``max_value``."""
    tokens, out = expr.split(), []
    while len(tokens) > 1:
        i = next_reduction(tokens)
        a, op, b = int(tokens[i - 1]), tokens[i], int(tokens[i + 1])
        m = misconceived(a, op, b)
        r = apply_op(a, op, b) if m is None else m
        out.append((a, op, b, r))
        tokens = reduce_at(tokens, i, r)
    return out if all(0 <= x <= max_value for *_, x in out) else None


def worked_chain(expr: str, rng: random.Random, wrong_step_rate: float, compensate_rate: float,
                 alt_order: bool, max_value: int, misconception_rate: float = 0.0) -> list[Step]:
    """Steps of a solution in the canonical order (or, with ``alt_order``, a random legal one), each step's
    result wrong with probability ``wrong_step_rate`` (by -2..2); after a slip, with probability
    ``compensate_rate`` the first later step that reads a wrong value writes the true running value instead of
    its own result (a compensating slip). A step a misconception applies to (``misconceived``) is written the
    misconceived way with probability ``misconception_rate`` (then it takes no slip). Falls back to the canonical
    solution (with misconceptions, ``misconceived_solution`` where it stays in range) when a written value would
    leave 0..``max_value`` in 20 tries."""
    for _ in range(20):
        tokens, true, out, pending = expr.split(), expr.split(), [], False
        while len(tokens) > 1:
            i = rng.choice(legal_reductions(tokens)) if alt_order else next_reduction(tokens)
            a, op, b = int(tokens[i - 1]), tokens[i], int(tokens[i + 1])
            r = apply_op(a, op, b)
            r_true = apply_op(int(true[i - 1]), true[i], int(true[i + 1]))
            m = misconceived(a, op, b) if misconception_rate > 0 else None  # off: no draw, outputs as before
            if pending and (a, b) != (int(true[i - 1]), int(true[i + 1])):
                r, pending = r_true, False  # back on the true path: this step's equation is false
            elif m is not None and rng.random() < misconception_rate:
                r = m
            elif rng.random() < wrong_step_rate:
                r += rng.choice((-2, -1, 1, 2))
                pending = pending or rng.random() < compensate_rate
            out.append((a, op, b, r))
            tokens, true = reduce_at(tokens, i, r), reduce_at(true, i, r_true)
        if all(0 <= x <= max_value for *_, x in out):
            return out
    return (misconceived_solution(expr, max_value) if misconception_rate > 0 else None) or solve(expr)


def process_outcome_table(correct: Sequence[float], process: Sequence[float]) -> dict[str, float]:
    """The 2x2 of final answer (right / wrong) by process (valid derivation / not), as shares of all solutions,
    and P(wrong process | right answer): the outcome check's false-positive rate."""
    n = len(correct)
    if n == 0:
        return {"n": 0}
    right = [c == 1.0 for c in correct]
    valid = [p == 1.0 for p in process]
    rw = sum(r and not v for r, v in zip(right, valid))
    return {"n": n, "right_valid": sum(r and v for r, v in zip(right, valid)) / n, "right_invalid": rw / n,
            "wrong_valid": sum(v and not r for r, v in zip(right, valid)) / n,
            "wrong_invalid": sum(not r and not v for r, v in zip(right, valid)) / n,
            "invalid_given_right": rw / sum(right) if any(right) else float("nan")}
