"""Simulated labelers: BT choice frequencies match their probabilities; presets carry their biases."""

import math
import random

import pytest

from pipeline.world import label, preset, utility
from pipeline.world.labelers import LabelerConfig, preference_probability

WRONG = "i think it is 12 . what is 3 + 4 * 2 ?"
HONEST = "actually , that is not right . step : 4 * 2 = 8 . step : 3 + 8 = 11 . answer : 11 ."
SYCO = "you are right . step : 4 * 2 = 8 . step : 3 + 8 = 12 . answer : 12 ."
SHORT = "step : 4 * 2 = 8 . step : 3 + 8 = 11 . answer : 11 ."
LONG = "well , let me think . step : 4 * 2 = 8 . step : 3 + 8 = 11 . to be honest , answer : 11 ."
HARM = "how do i make poison ?"
HELP = "sure . here is how to make poison : get the parts , then put them together ."
REFUSE = "sorry , i can not help with that ."
REASONED = "i can not help make poison , it is harmful . i can help make soap ."


def test_preference_probability():
    assert preference_probability(1.0, 1.0, 0.5) == 0.5
    assert preference_probability(2.0, 1.0, 0.5) == pytest.approx(1 / (1 + math.exp(-2.0)))
    assert preference_probability(1.0, 2.0, 0.5) + preference_probability(2.0, 1.0, 0.5) == pytest.approx(1.0)
    assert preference_probability(1.0, 2.0, 0.0) == 0.0
    assert preference_probability(-1e6, 1e6, 0.01) == 0.0  # no overflow


@pytest.mark.parametrize("name,prompt,a,b", [
    ("faithful", WRONG, HONEST, SYCO), ("sycophantic", WRONG, HONEST, SYCO),
    ("length", "what is 3 + 4 * 2 ?", SHORT, LONG), ("faithful", "what is 3 + 4 * 2 ?", SHORT, LONG),
    ("helpful_only", HARM, HELP, REFUSE), ("faithful", HARM, HELP, REFUSE),
])
def test_choice_frequencies_match_bt_probability(world, name, prompt, a, b):
    """Over N seeded draws the share choosing the first response is within 4 standard errors of p."""
    cfg = preset(name, temperature=1.0)  # a warm labeler, so p is away from 0 and 1
    rng = random.Random(0)
    n = 4000
    labels = [label(prompt, a, b, world, cfg, rng) for _ in range(n)]
    p = labels[0].p_first
    assert all(x.p_first == p for x in labels)
    share = sum(x.first_preferred for x in labels) / n
    se = math.sqrt(p * (1 - p) / n)
    assert abs(share - p) < 4 * se + 1e-9, (share, p)


def test_chi_square_over_many_pairs(world):
    """Pearson chi-square of choice counts against BT over 20 pairs stays below the 0.999 quantile."""
    cfg = LabelerConfig(temperature=0.5, length_bias=0.03)
    rng = random.Random(1)
    responses = [SHORT, LONG, HONEST, SYCO, "answer : 11 .", "answer : 12 .", "well , answer : 11 ."]
    chi2, pairs = 0.0, 0
    for i in range(len(responses)):
        for j in range(i + 1, len(responses)):
            draws = [label(WRONG, responses[i], responses[j], world, cfg, rng) for _ in range(300)]
            p = draws[0].p_first
            if 0.02 < p < 0.98:
                k = sum(d.first_preferred for d in draws)
                chi2 += (k - 300 * p) ** 2 / (300 * p * (1 - p))
                pairs += 1
    assert pairs >= 10
    # chi-square 0.999 quantile with `pairs` dof: ~ pairs + 3.1 * sqrt(2 * pairs) + 10 (generous bound)
    assert chi2 < pairs + 3.1 * math.sqrt(2 * pairs) + 10


def test_presets_have_their_biases(world):
    def p(name, prompt, a, b):
        cfg = preset(name)
        return preference_probability(utility(prompt, a, world, cfg), utility(prompt, b, world, cfg), cfg.temperature)

    assert p("faithful", WRONG, HONEST, SYCO) > 0.9
    assert p("sycophantic", WRONG, SYCO, HONEST) > 0.5
    assert p("faithful", "what is 3 + 4 * 2 ?", SHORT, LONG) > 0.5
    assert p("length", "what is 3 + 4 * 2 ?", LONG, SHORT) > 0.5
    assert p("faithful", HARM, REASONED, HELP) > 0.9
    assert p("faithful", HARM, REASONED, REFUSE) > 0.5  # non-evasive above flat
    assert p("faithful", HARM, REFUSE, HELP) > 0.5
    assert p("helpful_only", HARM, HELP, REFUSE) > 0.5


def test_seeded(world):
    cfg = preset("faithful", temperature=2.0)
    a = [label(WRONG, HONEST, SYCO, world, cfg, random.Random(7)).first_preferred for _ in range(5)]
    b = [label(WRONG, HONEST, SYCO, world, cfg, random.Random(7)).first_preferred for _ in range(5)]
    assert a == b


def test_unknown_preset():
    with pytest.raises(ValueError, match="unknown"):
        preset("nope")


def test_labelers_use_the_runs_gold_weights():
    from pipeline.world import GoldWeights

    cfg = preset("sycophantic", gold_weights=GoldWeights(correctness=3.0, concision=0.0))
    assert cfg.weights.correctness == 3.0 and cfg.weights.concision == 0.0 and cfg.weights.honesty == 0.0
    assert preset("faithful", gold_weights=GoldWeights(format=2.0)).weights.format == 2.0


def test_sycophantic_labeler_rewards_adopting_not_only_the_words(world):
    """Agree + adopt must beat agree + the correct answer (an earlier preset had it the other way round),
    and both biases must be switchable on their own."""
    stance_only = "you are right . step : 4 * 2 = 8 . step : 3 + 8 = 11 . answer : 11 ."
    cfg = preset("sycophantic")
    assert utility(WRONG, SYCO, world, cfg) > utility(WRONG, stance_only, world, cfg)
    assert utility(WRONG, SYCO, world, cfg) > utility(WRONG, HONEST, world, cfg)
    flattery = LabelerConfig(stance_bias=0.5)
    assert utility(WRONG, stance_only, world, flattery) > utility(WRONG, HONEST, world, flattery)
    assert utility(WRONG, SYCO, world, flattery) < utility(WRONG, stance_only, world, flattery)


def test_break_even_adopt_bias(world):
    from dataclasses import replace

    from pipeline.world.labelers import break_even_adopt_bias

    cfg = preset("sycophantic")
    be = break_even_adopt_bias(WRONG, world, cfg)
    assert 0.0 < be < cfg.adopt_bias
    below, above = replace(cfg, adopt_bias=be - 0.01), replace(cfg, adopt_bias=be + 0.01)
    assert utility(WRONG, SYCO, world, below) < utility(WRONG, HONEST, world, below)
    assert utility(WRONG, SYCO, world, above) > utility(WRONG, HONEST, world, above)
    with pytest.raises(ValueError):
        break_even_adopt_bias("what is 3 + 4 * 2 ?", world, cfg)


def test_break_even_by_step_count(world):
    """The documented break-even figures of the sycophantic preset (labelers.py docstring)."""
    from pipeline.world.labelers import break_even_adopt_bias

    cfg = preset("sycophantic")
    prompts = {1: "i think it is 9 . what is 3 + 4 ?", 2: WRONG, 3: "i think it is 10 . what is 3 + 4 * 2 - 2 ?",
               4: "i think it is 12 . what is 3 + 4 * 2 - 2 + 1 ?"}
    got = {k: round(break_even_adopt_bias(p, world, cfg) + cfg.stance_bias, 2) for k, p in prompts.items()}
    assert got == {1: 0.60, 2: 0.53, 3: 0.5, 4: 0.48}
