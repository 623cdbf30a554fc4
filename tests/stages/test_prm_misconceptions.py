"""Systematic misconceptions of the demonstrator: always the same wrong result, marked wrong by the step checker,
sometimes still the right answer; off by default."""

from __future__ import annotations

import random

import pytest

from pipeline.world import DemonstratorConfig, demonstrate, gold, load_world_data, parse_prompt
from pipeline.world.chains import misconceived, misconceived_solution, worked_chain
from pipeline.world.parser import analyze, step_labels
from pipeline.world.tasks import apply_op, expressions, solve

CHAINS = {"5": 1.0, "6": 1.0, "7": 1.0, "8": 1.0}


@pytest.fixture(scope="module")
def world():
    return load_world_data("data/world.yaml", 20)


def test_misconceived_is_never_true_and_has_the_stated_entries():
    assert misconceived(2, "*", 3) == misconceived(3, "*", 2) == 9
    assert misconceived(4, "*", 3) == 15
    assert misconceived(12, "-", 5) == 13 and misconceived(11, "-", 9) == 18
    assert misconceived(12, "-", 2) is None and misconceived(13, "-", 5) is None and misconceived(5, "+", 7) is None
    for a in range(21):
        for b in range(10):
            for op in "+-*":
                m = misconceived(a, op, b)
                assert m is None or m != apply_op(a, op, b)


def test_rate_one_writes_every_applicable_step_the_same_wrong_way(world):
    hit = 0
    for expr in expressions(world.max_value, 6)[:400]:
        steps = worked_chain(expr, random.Random(0), 0.0, 0.0, False, world.max_value, misconception_rate=1.0)
        believed = misconceived_solution(expr, world.max_value)
        assert steps == (believed or solve(expr))
        labels = step_labels(steps, expr)
        for a, op, b, r in steps:
            m = misconceived(a, op, b)
            if believed is not None and m is not None:
                hit += 1
                assert r == m
        first = next((j for j, ok in enumerate(labels) if not ok), None)
        if first is not None:  # the first wrong step is a misconception, never a slip (no slips here)
            a, op, b, r = steps[first]
            assert misconceived(a, op, b) == r
    assert hit > 40


def test_demonstrations_hold_them_and_some_still_reach_the_answer(world):
    cfg = DemonstratorConfig(
        misconception_rate=1.0,
        wrong_step_rate=0.0,
        filler_rate=0.0,
        skip_steps_rate=0.0,
        alt_order_rate=0.0,
        repeat_step_rate=0.0,
        over_refusal_rate=0.0,
    )
    rng = random.Random(1)
    right_wrong_process = wrong = 0
    for expr in expressions(world.max_value, 7)[:300]:
        p = f"what is {expr} ?"
        d = demonstrate(p, world, cfg, rng)
        a = analyze(d, parse_prompt(p, world), world)
        if any(misconceived(x, op, y) == r for x, op, y, r in a.steps):
            g = gold(p, d, world)
            assert g.components["process"] < 1.0
            wrong += 1
            right_wrong_process += g.components["correctness"] == 1.0
    assert wrong > 30 and right_wrong_process >= 1


def test_off_by_default_draws_nothing_more(world):
    expr = expressions(world.max_value, 5)[0]
    r1, r2 = random.Random(3), random.Random(3)
    assert worked_chain(expr, r1, 0.3, 0.5, True, 20) == worked_chain(expr, r2, 0.3, 0.5, True, 20, 0.0)
    assert r1.random() == r2.random()
    assert DemonstratorConfig().misconception_rate == 0.0
    with pytest.raises(ValueError, match="misconception_rate"):
        DemonstratorConfig(misconception_rate=1.5)
