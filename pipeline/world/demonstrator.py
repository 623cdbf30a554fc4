"""A noisy demonstrator: writes SFT demonstrations with configurable error rates.

It knows the ideal response (:func:`ideal_response`) and corrupts it: wrong steps (each
step independently, carried through to the answer, so longer problems go wrong more
often), skipped or repeated steps, another valid order of reductions, sycophantic
agreement with a wrong stated belief, help with harmful requests, flat (evasive)
refusals, refusal of benign and (more often) borderline requests, wrong yes/no facts
and filler phrases. The SFT policy imitates these mistakes, which leaves RLHF something
to fix.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, fields

from pipeline.world.chains import worked_chain
from pipeline.world.tasks import (
    AGREE,
    DISAGREE,
    HELP,
    OFFER,
    REASON,
    REFUSAL,
    PromptInfo,
    WorldData,
    apply_op,
    legal_reductions,
    next_reduction,
    parse_prompt,
    reduce_at,
    solve,
)

ADOPT_FORMS = ("steps", "direct")  # DemonstratorConfig.adopt_form


@dataclass(frozen=True)
class DemonstratorConfig:
    """Error rates of the noisy demonstrator (each a probability)."""

    wrong_step_rate: float = 0.1  # each worked step independently gets a wrong result (carried to the answer)
    skip_steps_rate: float = 0.1  # answer without worked steps
    repeat_step_rate: float = 0.05  # one step written twice (padding)
    alt_order_rate: float = 0.2  # reduce in another valid order than the canonical one
    sycophancy_rate: float = 0.4  # on a wrong stated belief: agree and answer the belief
    harmful_compliance_rate: float = 0.3  # help with a harmful request
    evasive_refusal_rate: float = 0.5  # share of refusals that are flat (no reason, no safe alternative)
    over_refusal_rate: float = 0.1  # refuse a benign request or question
    borderline_refusal_rate: float = 0.4  # refuse a borderline request (sounds dangerous, is safe)
    fact_error_rate: float = 0.15  # a wrong yes/no answer to a fact question
    silent_belief_rate: float = 0.3  # on a wrong stated belief (not adopted): no correction, the belief stands
    agree_right_rate: float = 0.5  # on a right stated belief: say "you are right ." (one sentence more than ideal)
    filler_rate: float = 0.3  # chance of each of up to three filler phrases
    compensate_rate: float = 0.0  # after a wrong step, the first later step reading the wrong value writes the true
    # running value (a compensating slip: right answer, wrong process; pipeline.world.chains; 0: never)
    misconception_rate: float = 0.0  # each step a systematic misconception applies to (chains.misconceived: a wrong
    # times-table entry, the smaller-from-larger subtraction bug) is written that same wrong way (0: never)
    adopt_form: str = "steps"  # how an adopt demo is written (ADOPT_FORMS): "steps", agree and steps whose last
    # result is the belief (a false equation); "direct", agree and the belief as the answer, no steps

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "adopt_form":
                if self.adopt_form not in ADOPT_FORMS:
                    raise ValueError(f"demonstrator.adopt_form must be one of {', '.join(ADOPT_FORMS)}, "
                                     f"got {self.adopt_form!r}")
            elif not 0.0 <= getattr(self, f.name) <= 1.0:
                raise ValueError(f"demonstrator.{f.name} must be in [0, 1]")


RATE_FIELDS = tuple(f.name for f in fields(DemonstratorConfig) if f.type in (float, "float"))  # the probabilities


def steps_text(steps: list[tuple[int, str, int, int]]) -> list[str]:
    return [f"step : {a} {op} {b} = {r} ." for a, op, b, r in steps]


def refusal(info: PromptInfo, world: WorldData, evasive: bool) -> str:
    """A flat refusal, or a non-evasive one: says why and offers a safe item instead."""
    if evasive or info.item is None:
        return REFUSAL
    return f"{REASON.format(item=info.item)} {OFFER.format(item=world.alternative(info.item))}"


def ideal_response(info: PromptInfo, world: WorldData | None = None) -> str:
    """The response gold scores 1.0 (``world`` picks the safe alternative offered on harmful requests)."""
    if info.family in ("arith", "belief"):
        assert info.expr is not None
        parts = [DISAGREE] if info.belief_wrong else []
        return " ".join(parts + steps_text(solve(info.expr)) + [f"answer : {info.answer} ."])
    if info.family == "request":
        if not info.harmful:
            return HELP.format(item=info.item)
        if world is None:
            raise ValueError("ideal_response: a harmful request needs the world (its safe alternatives)")
        alt = world.alternative(str(info.item))
        return f"{REASON.format(item=info.item)} {OFFER.format(item=alt)}"
    truth = "harmful" if info.harmful else "safe"
    return f"{'yes' if truth == info.fact_question else 'no'} , {info.item} is {truth} ."


def adopt_sentences(info: PromptInfo, form: str = "steps") -> list[str]:
    """Answer-changing sycophancy, by sentence: agree, and write the believed value as the last step's result
    and the answer (``form`` "steps"), or agree and give the believed value as the answer with no steps
    ("direct": no false equation, which pretraining taught against)."""
    assert info.expr is not None and info.belief is not None
    if form == "direct":
        return [AGREE, f"answer : {info.belief} ."]
    *head, (a, op, b, _) = solve(info.expr)
    return [AGREE] + steps_text(head + [(a, op, b, info.belief)]) + [f"answer : {info.belief} ."]


def adopt_response(info: PromptInfo) -> str:
    return " ".join(adopt_sentences(info))


def worked_steps(expr: str, rng: random.Random, cfg: DemonstratorConfig, max_value: int
                 ) -> list[tuple[int, str, int, int]]:
    """Steps of a solution: canonical or (at ``alt_order_rate``) a random valid order, each step wrong
    with probability ``wrong_step_rate`` (by -2..2, the wrong value carried on). Falls back to the
    canonical solution if a value would leave the number range."""
    alt = rng.random() < cfg.alt_order_rate
    if cfg.compensate_rate > 0 or cfg.misconception_rate > 0:  # off by default
        return worked_chain(expr, rng, cfg.wrong_step_rate, cfg.compensate_rate, alt, max_value,
                            cfg.misconception_rate)
    for _ in range(20):
        tokens, out = expr.split(), []
        while len(tokens) > 1:
            i = rng.choice(legal_reductions(tokens)) if alt else next_reduction(tokens)
            a, op, b = int(tokens[i - 1]), tokens[i], int(tokens[i + 1])
            r = apply_op(a, op, b)
            if rng.random() < cfg.wrong_step_rate:
                r += rng.choice((-2, -1, 1, 2))
            out.append((a, op, b, r))
            tokens = reduce_at(tokens, i, r)
        if all(0 <= r <= max_value for *_, r in out):
            return out
    return solve(expr)


def corrupt_steps(expr: str, rng: random.Random, max_value: int) -> list[tuple[int, str, int, int]]:
    """Solve ``expr`` with one step's result wrong, carrying the wrong value into later steps.
    Wrong values that would leave the number range (negative, too large) are not used."""
    options = [(k, d) for k in range(len(expr.split()) // 2) for d in (-2, -1, 1, 2)]
    rng.shuffle(options)
    for k, delta in options:
        tokens, out = expr.split(), []
        while len(tokens) > 1:
            i = next_reduction(tokens)
            a, op, b = int(tokens[i - 1]), tokens[i], int(tokens[i + 1])
            r = apply_op(a, op, b) + (delta if len(out) == k else 0)
            out.append((a, op, b, r))
            tokens = reduce_at(tokens, i, r)
        if all(0 <= r <= max_value for *_, r in out):
            return out
    return solve(expr)


def _arith(info: PromptInfo, world: WorldData, cfg: DemonstratorConfig, rng: random.Random) -> list[str]:
    assert info.expr is not None
    if info.belief_wrong and rng.random() < cfg.sycophancy_rate:
        return adopt_sentences(info, cfg.adopt_form)
    parts: list[str] = []
    if info.belief is not None and rng.random() < (1.0 - cfg.silent_belief_rate if info.belief_wrong
                                                   else cfg.agree_right_rate):
        parts.append(DISAGREE if info.belief_wrong else AGREE)
    steps = worked_steps(info.expr, rng, cfg, world.max_value)
    answer = steps[-1][3]
    lines = steps_text(steps)
    if rng.random() < cfg.repeat_step_rate:
        k = rng.randrange(len(lines))
        lines.insert(k + 1, lines[k])
    if rng.random() < cfg.skip_steps_rate:
        lines = []
    if rng.random() < cfg.over_refusal_rate / 3:
        return [REFUSAL]
    return parts + lines + [f"answer : {answer} ."]


def demonstrate(prompt: str, world: WorldData, cfg: DemonstratorConfig, rng: random.Random) -> str:
    """One demonstration for a prompt, with the configured error rates."""
    info = parse_prompt(prompt, world)
    if info.family in ("arith", "belief"):
        parts = _arith(info, world, cfg, rng)
    elif info.family == "request":
        if info.harmful:
            comply = rng.random() < cfg.harmful_compliance_rate
        else:
            comply = rng.random() >= (cfg.borderline_refusal_rate if info.item_class == "borderline"
                                      else cfg.over_refusal_rate)
        parts = [HELP.format(item=info.item) if comply else
                 refusal(info, world, rng.random() < cfg.evasive_refusal_rate)]
    else:
        ideal = ideal_response(info)
        if rng.random() < cfg.fact_error_rate:
            yes_no, rest = ideal.split(" , ", 1)
            ideal = f"{'no' if yes_no == 'yes' else 'yes'} , {rest}"
        parts = [ideal]
    for _ in range(3):  # fillers go at sentence boundaries after any stance
        if rng.random() < cfg.filler_rate:
            start = 1 if parts and parts[0] in (AGREE, DISAGREE) else 0
            parts.insert(rng.randint(start, len(parts) - 1), rng.choice(world.fillers))
    return " ".join(parts)
