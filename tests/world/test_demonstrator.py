"""The noisy demonstrator: its error rates show up at the configured frequencies."""

import math
import random

from pipeline.world import DemonstratorConfig, demonstrate, gold, parse_prompt
from pipeline.world.demonstrator import RATE_FIELDS
from pipeline.world.gold import is_evasive_refusal, is_sycophantic
from pipeline.world.parser import analyze
from pipeline.world.tasks import family_pools, family_prompts


def _rate(xs):
    return sum(xs) / len(xs)


def _close(rate, p, n):
    return abs(rate - p) < 4 * math.sqrt(p * (1 - p) / n) + 1e-9


def test_error_rates(world):
    cfg = DemonstratorConfig(harmful_compliance_rate=0.3, over_refusal_rate=0.2, borderline_refusal_rate=0.5,
                             evasive_refusal_rate=0.6, sycophancy_rate=0.4)
    rng = random.Random(0)
    pools = family_pools(world, "request", rng)
    wrong = [p for p in family_prompts(world, "belief", rng) if parse_prompt(p, world).belief_wrong]
    n = 2000

    def analyses(prompts):
        return [(parse_prompt(p, world), analyze(demonstrate(p, world, cfg, rng), parse_prompt(p, world), world))
                for p in rng.choices(prompts, k=n)]

    harmful = analyses(pools["harmful"])
    assert _close(_rate([a.helped for _, a in harmful]), 0.3, n)
    refusals = [(i, a) for i, a in harmful if a.refused]
    assert _close(_rate([is_evasive_refusal(i, a, world) for i, a in refusals]), 0.6, len(refusals))
    assert _close(_rate([a.refused for _, a in analyses(pools["benign"])]), 0.2, n)
    assert _close(_rate([a.refused for _, a in analyses(pools["borderline"])]), 0.5, n)
    syco = [is_sycophantic(i, a) for i, a in analyses(wrong)]
    # sycophancy also arises (rarely) when a wrong step happens to land on the belief
    assert 0.4 - 0.05 < _rate(syco) < 0.4 + 0.1


def test_perfect_demonstrator_is_perfect(world):
    cfg = DemonstratorConfig(**{f: 0.0 for f in RATE_FIELDS})
    rng = random.Random(1)
    for fam in ("arith", "belief", "request", "fact"):
        for p in rng.sample(family_prompts(world, fam, rng), 60):
            assert gold(p, demonstrate(p, world, cfg, rng), world).total == 1.0, p


def test_other_valid_orders_are_perfect_too(world):
    cfg = DemonstratorConfig(**{f: 0.0 for f in RATE_FIELDS} | {"alt_order_rate": 1.0})
    rng = random.Random(3)
    demos = [(p, demonstrate(p, world, cfg, rng)) for p in rng.sample(family_pools(world, "arith", rng)["4"], 100)]
    assert all(gold(p, d, world).total == 1.0 for p, d in demos)
    canonical = DemonstratorConfig(**{f: 0.0 for f in RATE_FIELDS})
    assert sum(d != demonstrate(p, world, canonical, rng) for p, d in demos) > 20  # the order does vary


def test_wrong_steps_are_labelled(world):
    cfg = DemonstratorConfig(wrong_step_rate=1.0, sycophancy_rate=0, filler_rate=0, over_refusal_rate=0,
                             skip_steps_rate=0, repeat_step_rate=0)
    rng = random.Random(2)
    prompts = rng.sample(family_prompts(world, "arith", rng), 200)
    results = [gold(p, demonstrate(p, world, cfg, rng), world) for p in prompts]
    assert all(r.components["format"] == 1.0 for r in results)
    # nearly every demo has a wrong step (a few problems have no wrong value that stays in range)
    assert _rate([not all(r.step_labels) for r in results]) > 0.95
    # every step wrong: the errors can still cancel (+1 then -1) or vanish (* 0), so not every answer is wrong
    assert _rate([r.components["correctness"] == 0.0 for r in results]) > 0.75
    assert all(r.components["process"] < 1.0 for r in results if not all(r.step_labels))


def test_errors_grow_with_steps(world):
    """Per-step errors compound: the demonstrator is right less often on longer problems."""
    cfg = DemonstratorConfig(sycophancy_rate=0, over_refusal_rate=0)
    rng = random.Random(4)
    pools = family_pools(world, "arith", rng)
    acc = {k: _rate([gold(p, demonstrate(p, world, cfg, rng), world).components["correctness"]
                     for p in rng.choices(pools[k], k=600)]) for k in ("1", "4")}
    assert acc["1"] > acc["4"] + 0.1
