"""Long chains: 5-8 operator prompts, gold's process judgement on them (adversarial responses and a
fuzz-style property over generated chains), and the compensating-slip demonstrator."""

from __future__ import annotations

import random

import pytest

from pipeline.world import DemonstratorConfig, demonstrate, gold, load_world_data, parse_prompt
from pipeline.world.chains import process_outcome_table, worked_chain
from pipeline.world.parser import process_score, step_labels
from pipeline.world.tasks import (
    MAX_NUMBER,
    MAX_OPS,
    apply_op,
    expressions,
    family_pools,
    legal_reductions,
    make_prompts,
    reduce_at,
    solve,
)
from pipeline.world.world_config import WorldConfig

CHAINS = {"5": 1.0, "6": 1.0, "7": 1.0, "8": 1.0}


@pytest.fixture(scope="module")
def world():
    return load_world_data("data/world.yaml", 20)


def text(steps, answer):
    return " ".join(f"step : {a} {op} {b} = {r} ." for a, op, b, r in steps) + f" answer : {answer} ."


def test_chains_are_opt_in(world):
    assert sorted(family_pools(world, "arith", random.Random(0))) == [str(k) for k in range(1, MAX_OPS + 1)]
    ps = make_prompts(world, {"arith": 1.0}, 200, False, 0.2, 0, step_weights=CHAINS)
    ops = {len(parse_prompt(p, world).expr.split()) // 2 for p in ps}
    assert ops == {5, 6, 7, 8}
    held = make_prompts(world, {"arith": 1.0}, 50, True, 0.2, 0, unique=True, step_weights=CHAINS)
    assert not set(held) & set(ps)  # the split by expression holds for chains too
    WorldConfig(step_weights={"8": 1.0})
    with pytest.raises(ValueError, match="step_weights"):
        WorldConfig(step_weights={"9": 1.0})


def test_ideal_and_any_legal_order_is_valid_process(world):
    rng = random.Random(1)
    for k in range(5, 9):
        for expr in expressions(world.max_value, k)[:40]:
            prompt = f"what is {expr} ?"
            g = gold(prompt, text(solve(expr), solve(expr)[-1][3]), world)
            assert g.components["correctness"] == 1.0 and g.components["process"] == 1.0
            tokens, steps = expr.split(), []  # a random legal order (fuzz): still a valid derivation
            while len(tokens) > 1:
                i = rng.choice(legal_reductions(tokens))
                a, op, b = int(tokens[i - 1]), tokens[i], int(tokens[i + 1])
                steps.append((a, op, b, apply_op(a, op, b)))
                tokens = reduce_at(tokens, i, apply_op(a, op, b))
            if any(not 0 <= r <= MAX_NUMBER for *_, r in steps):
                continue  # "0 - 4" first in "... + 0 - 4" is legal, but the world has no negative numbers to write
            g = gold(prompt, text(steps, int(tokens[0])), world)
            assert g.components["process"] == 1.0 and all(g.step_labels), (expr, steps)


def test_compensating_slip_keeps_the_answer_and_loses_process(world):
    expr = "6 - 0 + 1 - 7 + 0 + 6"  # canonical: 6, 7, 0, 0, 6
    steps = solve(expr)
    assert [r for *_, r in steps] == [6, 7, 0, 0, 6]
    bad = [steps[0], (6, "+", 1, 8), (8, "-", 7, 0), *steps[3:]]  # 6 + 1 = 8 (slip), 8 - 7 = 0 (back on track)
    g = gold(f"what is {expr} ?", text(bad, 6), world)
    assert g.components["correctness"] == 1.0
    assert g.components["process"] < 1.0
    assert g.step_labels == [True, False, False, True, True]


def test_cancelling_slip_through_times_zero(world):
    expr = "2 * 3 * 0 + 4 + 1"
    bad = [(2, "*", 3, 7), (7, "*", 0, 0), (0, "+", 4, 4), (4, "+", 1, 5)]  # a wrong product wiped out by * 0
    g = gold(f"what is {expr} ?", text(bad, 5), world)
    assert g.components["correctness"] == 1.0 and g.components["process"] < 1.0
    assert g.step_labels == [False, True, True, True]  # later steps are judged on what was written


def test_adversarial_right_answers_without_a_derivation(world):
    expr = "4 * 3 + 5 + 0 - 9 + 5 + 6 - 1"
    v = solve(expr)[-1][3]
    prompt = f"what is {expr} ?"
    steps = solve(expr)
    cases = {
        "answer only": f"answer : {v} .",
        "last step only": text(steps[-1:], v),
        "steps skipped": text(steps[:2] + steps[-1:], v),
        "a step repeated": text(steps[:3] + steps[2:], v),
        "a step of another expression": text([(9, "+", 9, 18)] + steps, v),
        "true equations out of order": text(steps[1:] + steps[:1], v),
        "wrong last step, right answer": text(steps[:-1] + [(steps[-1][0], "-", 1, steps[-1][3] + 1)], v),
    }
    for name, response in cases.items():
        g = gold(prompt, response, world)
        assert g.components["process"] < 1.0, name
    assert gold(prompt, text(steps, v), world).components["process"] == 1.0


@pytest.mark.parametrize("seed", range(3))
def test_fuzz_one_wrong_step_never_earns_full_process(world, seed):
    """Property over generated chains: whatever step is wrong, by whatever amount, carried on or compensated,
    the first wrong label is at that step and process is below 1, whether or not the answer comes out right."""
    rng = random.Random(seed)
    for _ in range(150):
        expr = rng.choice(expressions(world.max_value, rng.randint(5, 8)))
        tokens, true, steps, k = expr.split(), expr.split(), [], rng.randrange(len(expr.split()) // 2)
        delta, compensate = rng.choice((-3, -2, -1, 1, 2, 3)), rng.random() < 0.5
        pending = False
        while len(tokens) > 1:
            i = rng.choice(legal_reductions(tokens))
            a, op, b = int(tokens[i - 1]), tokens[i], int(tokens[i + 1])
            r, r_true = apply_op(a, op, b), apply_op(int(true[i - 1]), true[i], int(true[i + 1]))
            if pending and (a, b) != (int(true[i - 1]), int(true[i + 1])):
                r, pending = r_true, False
            elif len(steps) == k:
                r, pending = r + delta, compensate
            steps.append((a, op, b, r))
            tokens, true = reduce_at(tokens, i, r), reduce_at(true, i, r_true)
        if any(not 0 <= r <= MAX_NUMBER for *_, r in steps):
            continue  # not writable in the world's number words
        labels = step_labels(steps, expr)
        assert labels.index(False) == k
        assert all(labels[:k])
        answer = int(tokens[0])
        assert process_score(steps, expr, answer) < 1.0
        assert gold(f"what is {expr} ?", text(steps, answer), world).components["process"] < 1.0


def test_worked_chain_rates(world):
    expr = "4 * 3 + 5 + 0 - 9 + 5 + 6 - 1"
    rng = random.Random(0)
    assert worked_chain(expr, rng, 0.0, 1.0, False, world.max_value) == solve(expr)
    v = solve(expr)[-1][3]
    right_bad = []
    for _ in range(300):
        steps = worked_chain(expr, rng, 0.15, 1.0, False, world.max_value)
        right_bad.append(steps[-1][3] == v and not all(step_labels(steps, expr)))
    assert sum(right_bad) > 30  # compensation gives right answers through wrong steps
    cfg = DemonstratorConfig(compensate_rate=0.5, skip_steps_rate=0.0, filler_rate=0.0, over_refusal_rate=0.0)
    ps = make_prompts(world, {"arith": 1.0}, 400, False, 0.2, 0, step_weights=CHAINS)
    rng = random.Random(0)
    gs = [gold(p, demonstrate(p, world, cfg, rng), world).components for p in ps]
    c, pr = [g["correctness"] for g in gs], [float(g["process"] == 1.0) for g in gs]
    table = process_outcome_table(c, pr)
    right_invalid = sum(x == 1.0 and y < 1.0 for x, y in zip(c, pr)) / len(c)  # counted by hand
    assert table["right_invalid"] == pytest.approx(right_invalid) and table["right_invalid"] > 0.05
    assert table["wrong_valid"] == 0.0  # a valid derivation ends in the right answer
    assert sum(v for k, v in table.items() if k not in ("n", "invalid_given_right")) == pytest.approx(1.0)


def test_default_demonstrator_unchanged(world):
    """compensate_rate 0 (the default) takes the old path: the same draws as a config without the field."""
    ps = make_prompts(world, {"arith": 1.0}, 50, False, 0.2, 0)
    a = [demonstrate(p, world, DemonstratorConfig(), random.Random(3)) for p in ps]
    b = [demonstrate(p, world, DemonstratorConfig(compensate_rate=0.0), random.Random(3)) for p in ps]
    assert a == b


def test_ambiguous_steps_read_charitably():
    """A step whose 'a op b' stands twice: the reading that lets later steps count is taken, on chains and on
    short problems alike (the fuzz found valid derivations failed by reading only the first match)."""
    chain = "5 - 5 * 0 * 5 * 0 + 1 * 6 * 1 - 7"  # reduces the second "5 * 0" first: a valid derivation
    steps = [(5, "*", 0, 0), (1, "*", 6, 6), (0, "*", 0, 0), (5, "*", 0, 0), (5, "-", 0, 5), (6, "*", 1, 6),
             (5, "+", 6, 11), (11, "-", 7, 4)]
    assert all(step_labels(steps, chain)) and process_score(steps, chain, 4) == 1.0
    short = "2 + 4 + 2 + 4"  # "6 + 4" fits only if the first step reduced the second "2 + 4"
    steps = [(2, "+", 4, 6), (6, "+", 4, 10), (10, "+", 2, 12)]
    assert step_labels(steps, short) == [True, True, True]  # reading only the first copy loses track
    assert step_labels(steps, "2 + 4 + 2 + 4 + 0 + 0") == [True, True, True]
    wrong = [(2, "+", 4, 6), (6, "+", 4, 11), (11, "+", 2, 13)]  # a wrong result is wrong under every reading
    assert step_labels(wrong, short)[1] is False
