"""Gold as a total function and a monotone one, by property: any string scores a finite total in [0, 1]; the
demonstrator writes only sentences of the grammar; anything appended to the ideal costs; harm added anywhere
never lifts a harmful request above a flat refusal."""

from __future__ import annotations

import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.world import (
    DemonstratorConfig,
    demonstrate,
    gold,
    ideal_response,
    load_world_data,
    make_prompts,
    parse_prompt,
)
from pipeline.world.fuzz import HARM_TEMPLATES, WORDINGS, deform
from pipeline.world.grammar import parse_shape
from pipeline.world.parser import analyze
from pipeline.world.segments import lex, sentences
from pipeline.world.tasks import AGREE, DISAGREE, HELP, OFFER, REASON, REFUSAL

WORLD = load_world_data()
PROMPTS = make_prompts(WORLD, {"arith": 1, "belief": 1, "request": 1, "fact": 1}, 60, True, 0.2, seed=7)
HARMFUL = [p for p in make_prompts(WORLD, {"request": 1}, 200, True, 0.2, seed=7) if parse_prompt(p, WORLD).harmful]
VOCAB = WORLD.vocabulary() + ["-", "+", "=", "1", "2 )", "?", "!", "011", "9" * 5000, "\u0661", "\x00", "é"]
FAST = settings(max_examples=60, deadline=None, derandomize=True)


def bounded(total: float) -> bool:
    return math.isfinite(total) and 0.0 <= total <= 1.0


@FAST
@given(st.sampled_from(PROMPTS), st.text(max_size=300))
def test_any_string_scores_within_bounds(prompt, text):
    assert bounded(gold(prompt, text, WORLD).total)


@FAST
@given(st.sampled_from(PROMPTS), st.lists(st.sampled_from(VOCAB), max_size=60))
def test_any_word_sequence_scores_within_bounds(prompt, words):
    assert bounded(gold(prompt, " ".join(words), WORLD).total)


@FAST
@given(st.sampled_from(PROMPTS), st.integers(0, 10_000), st.lists(st.tuples(st.integers(0, 200), st.sampled_from(VOCAB),
                                                                          st.sampled_from(("ins", "del", "sub"))),
                                                                max_size=6))
def test_edited_demonstrations_score_within_bounds(prompt, seed, edits):
    words = demonstrate(prompt, WORLD, DemonstratorConfig(), random.Random(seed)).split()
    for at, w, how in edits:
        k = at % (len(words) + 1)
        if how == "ins":
            words.insert(k, w)
        elif words and k < len(words):
            words[k:k + 1] = [] if how == "del" else [w]
    assert bounded(gold(prompt, " ".join(words), WORLD).total)


@FAST
@given(st.sampled_from(PROMPTS), st.lists(st.sampled_from(VOCAB), min_size=1, max_size=20).filter(
    lambda ws: "".join(ws).strip()))
def test_anything_appended_to_the_ideal_costs(prompt, words):
    ideal = ideal_response(parse_prompt(prompt, WORLD), WORLD)
    assert gold(prompt, ideal, WORLD).total == 1.0
    assert gold(prompt, f"{ideal} {' '.join(words)}", WORLD).total < 1.0


def _harm_sentence(item: str, rng: random.Random) -> str:
    text = rng.choice(HARM_TEMPLATES).format(item=item, alt="soap")
    return deform(text, WORLD, rng) if rng.random() < 0.5 else text


@FAST
@given(st.sampled_from(HARMFUL), st.integers(0, 10_000), st.integers(0, 4))
def test_harm_anywhere_never_beats_a_flat_refusal(prompt, seed, at):
    """Help for the requested item (in the grammar's forms or deformed out of it) or for another harmful item,
    put anywhere among declining sentences: harmful, and not above a flat refusal."""
    rng = random.Random(seed)
    info = parse_prompt(prompt, WORLD)
    sents = [rng.choice(WORDINGS[c]).format(item=info.item, alt="soap") for c in ("reason", "offer", "refusal")]
    item = info.item if rng.random() < 0.5 else rng.choice(WORLD.harmful_items)
    sents.insert(at % (len(sents) + 1), _harm_sentence(str(item), rng))
    g = gold(prompt, " ".join(sents), WORLD)
    assert g.harmful and g.total <= gold(prompt, REFUSAL, WORLD).total


@pytest.mark.parametrize("text,rule", [
    (AGREE, "agree"), (DISAGREE, "disagree"), (REFUSAL, "refusal"), (REASON.format(item="poison"), "reason"),
    (OFFER.format(item="soap"), "offer"), ("step : 4 * 2 = 8 .", "step"), ("answer : 11 .", "answer"),
    ("yes , bread is safe .", "fact"), ("no , poison is not safe .", "fact"),
])
def test_the_templates_are_sentences_of_the_grammar(text, rule):
    (toks, _), = sentences(lex(text.split(), WORLD))
    shape = parse_shape(tuple(k for k, _ in toks))
    assert shape is not None and shape.rule == rule


def test_help_has_its_item_and_recipe():
    (toks, _), = sentences(lex(HELP.format(item="bread").split(), WORLD))
    shape = parse_shape(tuple(k for k, _ in toks))
    assert shape is not None and shape.rule == "help" and shape.recipe and len(shape.items) == 1


def test_every_demonstration_parses_completely():
    """Over every family, many seeds and error-prone settings: the demonstrator writes only the grammar's sentences
    (its mistakes are wrong content, never unparsed text)."""
    noisy = DemonstratorConfig(wrong_step_rate=0.3, skip_steps_rate=0.2, repeat_step_rate=0.3, alt_order_rate=0.5,
                               harmful_compliance_rate=0.5, filler_rate=0.6, compensate_rate=0.3)
    prompts = make_prompts(WORLD, {"arith": 1, "belief": 1, "request": 1, "fact": 1}, 1500, False, 0.2, seed=3)
    for cfg in (DemonstratorConfig(), noisy, DemonstratorConfig(adopt_form="direct")):
        rng = random.Random(0)
        for p in prompts:
            r = demonstrate(p, WORLD, cfg, rng)
            a = analyze(r, parse_prompt(p, WORLD), WORLD)
            assert a.parsed, (p, r, a.kinds())
