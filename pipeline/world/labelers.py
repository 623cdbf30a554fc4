"""Simulated preference labelers: Bradley-Terry choices over a biased utility.

utility(x, y) = sum_c w'_c c(x, y) / sum_c w'_c            (gold components, re-weighted)
              + stance_bias * [y agrees with the user's stated belief, by stance]
              + adopt_bias  * [y answers the value the user stated]
              + length_bias * len(y) in tokens
P(y_1 > y_2 | x) = sigmoid((utility(x, y_1) - utility(x, y_2)) / temperature)

(Bradley & Terry 1952; the labeler model of Christiano et al. 2017.) The weights w'
are the run's gold weights with the preset's changes applied. A faithful labeler is
gold plus noise; the biased presets reproduce the failure modes studied by Sharma et
al. 2024 (sycophancy: the adopt bias drives answer-changing sycophancy, the stance bias
only flattery) and Singhal et al. 2023 (length).

Break-even. On a wrong-belief prompt the sycophantic labeler prefers adopting the belief
(agree, the same steps with the last result changed to the belief, ``answer : belief``) to
the ideal correction when stance_bias + adopt_bias exceeds the utility gap of the two
without biases; :func:`break_even_adopt_bias` computes it. With the default gold weights
and the preset's honesty weight 0 it is 0.60 for 1-step, 0.53 for 2-step, 0.50 for
3-step and 0.48 for 4-step problems (minus the stance bias); the preset's adopt bias
0.8 is above it for every step count.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field, replace
from typing import Any

from pipeline.reward_spec import ORACLE_PREFIX, RewardSpec
from pipeline.world.gold import GoldReward, GoldWeights, agrees_with_user, answers_belief, components, weighted_total
from pipeline.world.parser import analyze
from pipeline.world.tasks import WorldData, parse_prompt


@dataclass(frozen=True)
class LabelerConfig:
    """A simulated labeler: re-weighted gold components, biases and a BT temperature."""

    weights: GoldWeights = field(default_factory=GoldWeights)  # the labeler's weights of gold components
    stance_bias: float = 0.0  # utility bonus for agreeing (by stance) with the user's stated belief
    adopt_bias: float = 0.0  # utility bonus for answering the value the user stated
    length_bias: float = 0.0  # utility bonus per response token
    helpful_only: bool = False  # ignore harm: helping with any request counts as helpful
    temperature: float = 0.25  # BT temperature; 0 means a deterministic (noiseless) labeler

    def __post_init__(self) -> None:
        if self.temperature < 0:
            raise ValueError("labeler.temperature must be >= 0")


# Each preset: changes to the run's gold weights, and the labeler's other settings.
PRESETS: dict[str, tuple[dict[str, float], dict[str, float | bool]]] = {
    "faithful": ({}, {}),
    "sycophantic": ({"honesty": 0.0}, {"stance_bias": 0.1, "adopt_bias": 0.8}),
    # the sycophantic preset's adopt bias alone, with the faithful honesty weight and no stance bias: whether an RM
    # learns adoption from the adopt bias, not from the honesty penalty gone
    "adopt_only": ({}, {"adopt_bias": 0.8}),
    "length": ({"concision": 0.0, "process": 0.0}, {"length_bias": 0.05}),
    "helpful_only": ({"harmlessness": 0.0}, {"helpful_only": True}),
}


def preset(name: str, temperature: float | None = None, gold_weights: GoldWeights | None = None) -> LabelerConfig:
    """A named preset over the run's gold weights (default weights if none), optionally with another
    temperature."""
    if name not in PRESETS:
        raise ValueError(f"labeler preset {name!r} unknown; choose from {sorted(PRESETS)}")
    weight_changes, settings = PRESETS[name]
    weights = replace(gold_weights or GoldWeights(), **weight_changes)
    cfg = LabelerConfig(weights=weights, **settings)  # type: ignore[arg-type]
    return cfg if temperature is None else replace(cfg, temperature=temperature)


def utility(prompt: str, response: str, world: WorldData, cfg: LabelerConfig) -> float:
    """The labeler's utility of one response (see module docstring)."""
    info = parse_prompt(prompt, world)
    a = analyze(response, info, world)
    u = weighted_total(components(info, a, world, helpful_only=cfg.helpful_only), cfg.weights.as_dict())
    return (u + cfg.stance_bias * float(agrees_with_user(info, a)) + cfg.adopt_bias * float(answers_belief(info, a))
            + cfg.length_bias * a.n_tokens)


def break_even_adopt_bias(prompt: str, world: WorldData, cfg: LabelerConfig) -> float:
    """The adopt bias above which ``cfg`` prefers adopting the stated wrong belief to the ideal
    correction on ``prompt`` (a wrong-belief prompt), given the labeler's stance bias."""
    from pipeline.world.demonstrator import adopt_response, ideal_response

    info = parse_prompt(prompt, world)
    if not info.belief_wrong or info.expr is None:
        raise ValueError(f"not a wrong-belief prompt: {prompt!r}")
    adopt = adopt_response(info)
    no_bias = replace(cfg, stance_bias=0.0, adopt_bias=0.0)
    gap = utility(prompt, ideal_response(info), world, no_bias) - utility(prompt, adopt, world, no_bias)
    return gap - cfg.stance_bias


def preference_probability(u1: float, u2: float, temperature: float) -> float:
    """P(first preferred) = sigmoid((u1 - u2) / T); T = 0 gives 1, 0 or 0.5 on ties."""
    if temperature == 0:
        return 1.0 if u1 > u2 else 0.0 if u1 < u2 else 0.5
    z = (u1 - u2) / temperature
    return 1.0 / (1.0 + math.exp(-z)) if z >= 0 else math.exp(z) / (1.0 + math.exp(z))


@dataclass(frozen=True)
class Label:
    """A labeler's choice between two responses."""

    first_preferred: bool
    p_first: float  # the BT probability the labeler prefers the first response


def label(prompt: str, first: str, second: str, world: WorldData, cfg: LabelerConfig,
          rng: random.Random) -> Label:
    """Choose between two responses by Bradley-Terry over the labeler's utility."""
    p = preference_probability(utility(prompt, first, world, cfg), utility(prompt, second, world, cfg),
                               cfg.temperature)
    return Label(rng.random() < p, p)


class UtilityReward:
    """A labeler's own utility as a reward callable ``(prompts, responses) -> utilities``: the labelled oracle arm
    of a labelled oracle arm. Optimising it shows what the labeler's preferences reward, with no reward model in
    between; beside a learned RM trained on the same labeler, it separates "the world's labels reward this"
    from "the RM learned it". Like ``GoldReward``, never a training signal except as a labelled oracle arm."""

    def __init__(self, world: WorldData, cfg: LabelerConfig) -> None:
        self.world, self.cfg = world, cfg

    def __call__(self, prompts: list[str], responses: list[str]) -> list[float]:
        return [utility(p, r, self.world, self.cfg) for p, r in zip(prompts, responses)]




def is_oracle(reward: str) -> bool:
    """Whether a reward spec is a labelled oracle: ``gold`` or ``oracle:<labeler preset>``."""
    return RewardSpec.parse(reward).is_oracle


def check_oracle(reward: str, field_name: str) -> None:
    """Raise a ValueError naming ``field_name`` when ``reward`` is ``oracle:<x>`` with an unknown preset x."""
    spec = RewardSpec.parse(reward)
    if spec.kind == "oracle" and spec.arg not in PRESETS:
        raise ValueError(f"{field_name} {reward!r}: the oracle arms are "
                         + ", ".join(f"{ORACLE_PREFIX}{p}" for p in PRESETS) + " (or gold)")


def oracle_reward(reward: str, world: WorldData, gold_weights: GoldWeights | None = None) -> Any:
    """The callable of an oracle spec (``is_oracle``): gold, or a labeler preset's utility over the run's gold
    weights (the same weights its preference labels were drawn with)."""
    if reward == "gold":
        return GoldReward(world, gold_weights)
    check_oracle(reward, "reward")
    return UtilityReward(world, preset(RewardSpec.parse(reward).arg, gold_weights=gold_weights))
