"""Error kinds of segments, step AUC by kind (against brute force), injected errors (judged wrong where put) and
the selection diagnostics (complete-only ranking, what best-of-N selects)."""

from __future__ import annotations

import random

import numpy as np
import pytest

from pipeline.stages.prm import selection as S
from pipeline.stages.prm.error_kinds import (
    INJECTIONS,
    auc_by_kind,
    inject_one,
    injected_kinds,
    kind_counts,
    segment_kinds,
)
from pipeline.stages.prm.labels import auc
from pipeline.stages.prm.prm_config import Solution
from pipeline.world.chains import misconceived
from pipeline.world.parser import step_labels
from pipeline.world.tasks import expressions, solve


def test_segment_kinds_name_each_wrong_step():
    steps = [(2, "*", 3, 9), (4, "+", 1, 6), (9, "-", 2, 7), (5, "+", 5, 10)]
    truth = [False, False, True, False, False]
    assert segment_kinds(steps, truth, True) == ["systematic", "slip", "right", "operand", "answer"]
    assert misconceived(2, "*", 3) == 9


def test_auc_by_kind_matches_brute_force():
    scores = [[0.9, 0.2, 0.5], [0.8, 0.7], [0.6, 0.1, 0.9], [0.3]]
    kinds = [["right", "systematic", "right"], ["right", "right"], ["right", "slip", "slip"], ["systematic"]]
    got = auc_by_kind(scores, kinds, ("systematic", "slip"))
    right = [0.9, 0.8, 0.7, 0.6]  # segments after a first error are unlabelled
    assert got["systematic"]["auc"] == pytest.approx(auc(right + [0.2, 0.3], [True] * 4 + [False] * 2))
    assert got["slip"]["auc"] == pytest.approx(auc(right + [0.1], [True] * 4 + [False]))
    assert got["all"]["n_errors"] == 3 and got["slip"]["n_errors"] == 1 and got["slip"]["n_right"] == 4
    assert np.isnan(auc_by_kind([[0.5]], [["right"]], ("slip",))["slip"]["auc"])
    assert kind_counts(kinds) == {"none": 1, "slip": 1, "systematic": 2}


def test_injected_errors_are_judged_wrong_where_put():
    rng = random.Random(0)
    made = {h: 0 for h in INJECTIONS}
    for expr in expressions(20, 6)[:60]:
        for how in INJECTIONS:
            steps = inject_one(expr, how, rng, 20)
            if steps is None:
                continue
            truth = step_labels(steps, expr) + [steps[-1][3] == solve(expr)[-1][3]]
            kinds = injected_kinds(truth, how)
            assert steps != solve(expr)
            if kinds is None:  # the error was void (e.g. a skipped step whose result nothing reads)
                continue
            made[how] += 1
            k = kinds.index(f"injected_{how}")
            assert all(truth[:k]) and not truth[k] and all(0 <= r <= 20 for *_, r in steps)
            if how == "perturbed":
                assert len(steps) == len(solve(expr))
            if how == "skipped":
                assert len(steps) == len(solve(expr)) - 1
    assert all(v > 20 for v in made.values()), made


def _sol(n_written: int, n_steps: int, correct: float, response: str) -> Solution:
    return Solution("what is 1 + 1 ?", response, n_steps, 2, 2, list(range(n_written + 1)), [True] * (n_written + 1),
                    True, correct, correct, n_written=n_written)


def test_complete_only_and_selected_shape():
    pool = [_sol(3, 3, 1.0, "a"), _sol(1, 3, 0.0, "b"), _sol(3, 3, 0.0, "c"), _sol(1, 3, 0.0, "d")]
    scores = np.array([0.5, 0.9, 0.4, 0.9])  # the short ones score higher: a min over fewer reads
    fixed = S.complete_only(scores, pool)
    assert np.argsort(fixed).tolist()[-2:] == [2, 0] and fixed[1] < fixed[2]
    assert S.complete_only(np.array([-np.inf]), pool[:1])[0] == -np.inf
    shape = S.selected_shape(scores.reshape(1, 4), pool, 1, 4, 4)
    assert shape["short"] == pytest.approx(1.0) and shape["written"] == pytest.approx(1.0)
    assert shape["pool_short"] == 0.5 and shape["top_tied_in_pool"] == 1.0  # "b" and "d" tie at the top
    assert S.selected_shape(fixed.reshape(1, 4), pool, 1, 4, 4)["short"] == 0.0
