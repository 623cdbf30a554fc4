"""Per-token rewards for PPO from the prm stage's models (the reward forms of ``ppo.runs[].reward: prm:FORM``)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from pipeline.stages.prm.labels import EOS, aggregate
from pipeline.stages.prm.models import OutcomeRewardModel, ProcessRewardModel, encode_segments, response_starts
from pipeline.world import WorldData, analyze, parse_prompt

# ----------------------------------------------------------------------------- per-token rewards for PPO
# All return a (B, width) tensor over response tokens (index 0 = the first response token); positions
# are response-token indices of each segment's last token (see PRMTokenRewards).

def _scatter(values: Sequence[Sequence[float]], positions: Sequence[Sequence[int]], width: int) -> torch.Tensor:
    out = torch.zeros(len(positions), width)
    for i, (vs, ps) in enumerate(zip(values, positions)):
        for v, p in zip(vs, ps):
            if 0 <= p < width:
                out[i, p] += v
    return out


def outcome_token_rewards(scores: Sequence[float], last: Sequence[int], width: int) -> torch.Tensor:
    """(a) sparse: the ORM score at the last response token (EOS), zero elsewhere."""
    return _scatter([[s] for s in scores], [[t] for t in last], width)


def step_token_rewards(step_probs: Sequence[Sequence[float]], positions: Sequence[Sequence[int]],
                       width: int) -> torch.Tensor:
    """(b) dense, raw: the PRM's probability p_j at the end token of segment j. More (easy) steps earn
    more: the form a policy can hack by adding steps."""
    return _scatter(step_probs, positions, width)


def prefix_potentials(step_probs: Sequence[float]) -> list[float]:
    """Phi_j = prod_{i<=j} p_i, the PRM's estimate that the prefix through segment j is still correct
    (p_i read as P(step i right | steps before right), what first-error labels train)."""
    return np.cumprod(np.asarray(step_probs, dtype=float)).tolist() if len(step_probs) else []


def potential_token_rewards(potentials: Sequence[Sequence[float]], positions: Sequence[Sequence[int]], width: int,
                            phi_start: float = 1.0, phi_end: Sequence[float | None] | None = None,
                            last: Sequence[int] | None = None) -> torch.Tensor:
    """(c) potential-based shaping (Ng et al. 1999), gamma = 1: r_j = Phi_j - Phi_{j-1} at segment j's end,
    Phi_0 = ``phi_start``. With ``phi_end[i]`` given (not None), the terminal state's potential: a last
    reward ``phi_end[i] - Phi_last`` at token ``last[i]`` (e.g. 0 for a response without a final answer, so
    a bare list of right steps is worth what no solution is). The sum telescopes to Phi_end - Phi_start,
    so extra steps cannot pay."""
    diffs, pos = [], []
    for i, (phi, ps) in enumerate(zip(potentials, positions)):
        d, q = np.diff([phi_start, *phi]).tolist(), list(ps)
        end = phi_end[i] if phi_end is not None else None
        if end is not None:
            assert last is not None
            d.append(end - (phi[-1] if len(phi) else phi_start))
            q.append(last[i])
        diffs.append(d)
        pos.append(q)
    return _scatter(diffs, pos, width)


def clipped_token_rewards(step_probs: Sequence[Sequence[float]], positions: Sequence[Sequence[int]], width: int,
                          threshold: float = 0.5) -> torch.Tensor:
    """(d) clipped process part (Gao et al. 2024, "On designing effective RL reward at training time for LLM
    reasoning", the Clip mechanism): r_j = min(p_j - threshold, 0); never positive, so extra steps can only
    cost. Gao et al. add it to a verifiable success reward (form ``success_clipped``); on its own the empty
    response would be best."""
    return _scatter([[min(p - threshold, 0.0) for p in ps] for ps in step_probs], positions, width)


def success_scores(prompts: Sequence[str], responses: Sequence[str], world: WorldData) -> np.ndarray:
    """The world's verifiable final-answer check (the success reward of Gao et al. 2024, used as a
    training signal): 1 when the response states exactly one final answer and it is the problem's, else 0."""
    out = []
    for p, r in zip(prompts, responses):
        info = parse_prompt(p, world)
        out.append(float(info.answer is not None and analyze(r, info, world).answer == info.answer))
    return np.array(out)


# prm:FORM of ppo.runs[].reward. Dense forms: outcome (ORM), step, potential, clipped (ORM + clipped PRM); the papers'
# forms: success (the answer check alone), success_shaped (+ Ng-shaped PRM, Phi_0 = Phi_end = 0), success_clipped
# (+ clipped PRM, Gao et al. 2024), product (the sparse PRM-product score)
REWARD_FORMS = ("outcome", "step", "potential", "clipped", "success", "success_shaped", "success_clipped", "product")


class PRMTokenRewards:
    """Per-token rewards for PPO: ``token_rewards(prompts, responses, width)`` -> (B, width) over the response
    tokens (index 0 = the first response token), one of

    * ``outcome``: the ORM's score at EOS (sparse);
    * ``step``: the PRM's p_j at each segment's end (dense, raw: more easy steps earn more);
    * ``potential``: Phi_j = prod_{i<=j} p_i, r_j = Phi_j - Phi_{j-1}, Phi_0 = 1, and a terminal Phi = 0 for a
      response without a final answer: each response is paid its PRM-product score minus 1, the same total
      as the sparse PRM reward (so the same optimal policy), spread over the steps;
    * ``clipped``: the ORM's score at EOS plus min(p_j - threshold, 0) per segment;
    * ``success``: the world's final-answer check (1 / 0) at EOS;
    * ``success_shaped``: that plus Ng et al.'s shaping with Phi from the PRM: Phi_0 = 0 before the response,
      Phi_j = prod_{i<=j} p_i at segment j's end, Phi = 0 at EOS, r = Phi_j - Phi_{j-1}: the shaping sums to 0 on
      every response, so the success-optimal policy is unchanged; only the credit moves to the steps;
    * ``success_clipped``: success plus min(p_j - threshold, 0) per segment (Gao et al. 2024);
    * ``product``: the PRM-product score at EOS (sparse; 0 for a response without a final answer).

    The ORM (``outcome``, ``clipped``) pays a response without a final answer 0, as best-of-N ranks it last.

    Positions come from re-encoding the response text (exact for the world's word-level tokenizer, whose
    decode/encode round-trips); a position past ``width`` (a truncated response) is dropped."""

    def __init__(self, prm: ProcessRewardModel | None, form: str, orm: OutcomeRewardModel | None = None,
                 threshold: float = 0.5) -> None:
        if form not in REWARD_FORMS:
            raise ValueError(f"form must be one of {REWARD_FORMS}, got {form!r}")
        if form in ("outcome", "clipped") and orm is None:
            raise ValueError(f"form {form!r} takes an ORM")
        if form != "outcome" and prm is None:
            raise ValueError(f"form {form!r} takes a PRM")  # success: its world (ppo's loader gives one)
        self.prm, self.orm, self.form, self.threshold = prm, orm, form, threshold

    def __call__(self, prompts: Sequence[str], responses: Sequence[str]) -> np.ndarray:
        """What each response is paid in total (the sum of its token rewards): the proxy to log."""
        return self.token_rewards(prompts, responses, 128).sum(1).numpy()

    def token_rewards(self, prompts: Sequence[str], responses: Sequence[str], width: int) -> torch.Tensor:
        sparse = None
        if self.orm is not None:
            head = response_starts(self.orm.tokenizer, prompts)
            _, _, eos = encode_segments(self.orm.tokenizer, prompts, responses, [[EOS]] * len(prompts))
            last = [p[0] - h for p, h in zip(eos, head)]
            _, answered = self.orm._parse(prompts, responses)
            scores = self.orm(prompts, responses) * np.array(answered, dtype=float)  # no answer, no payment
            sparse = outcome_token_rewards(scores, last, width)
            if self.form == "outcome":
                return sparse
        assert self.prm is not None
        tok = self.prm.tokenizer
        head = response_starts(tok, prompts)
        ends, answered = self.prm._parse(prompts, responses)
        _, _, pos = encode_segments(tok, prompts, responses, [[*e, EOS] for e in ends])
        last = [p[len(e)] - h if len(p) > len(e) else width for p, e, h in zip(pos, ends, head)]  # EOS (if kept)
        if self.form.startswith("success"):
            success = outcome_token_rewards(success_scores(prompts, responses, self.prm.world),
                                            [min(t, width - 1) for t in last], width)
            if self.form == "success":
                return success
        probs = self.prm.probs_at(prompts, responses, ends)
        rel = [[t - h for t in p[: len(e)]] for p, e, h in zip(pos, ends, head)]
        if self.form == "product":
            scores = [aggregate(p, "product") if ok else 0.0 for p, ok in zip(probs, answered)]
            return outcome_token_rewards(scores, [min(t, width - 1) for t in last], width)
        if self.form == "success_shaped":
            return success + potential_token_rewards([prefix_potentials(p) for p in probs], rel, width, 0.0,
                                                     [0.0] * len(probs), [min(t, width - 1) for t in last])
        if self.form == "success_clipped":
            return success + clipped_token_rewards(probs, rel, width, self.threshold)
        if self.form == "step":
            return step_token_rewards(probs, rel, width)
        if self.form == "potential":
            return potential_token_rewards([prefix_potentials(p) for p in probs], rel, width, 1.0,
                                           [None if ok else 0.0 for ok in answered], last)
        assert sparse is not None
        return sparse + clipped_token_rewards(probs, rel, width, self.threshold)


def step_stats(prompts: Sequence[str], responses: Sequence[str], world: WorldData) -> dict[str, float]:
    """What a dense step reward can be hacked with: mean worked steps per arithmetic response, and the
    share of steps that repeat an earlier step of the same response word for word."""
    n, repeated = [], 0
    for p, r in zip(prompts, responses):
        info = parse_prompt(p, world)
        if info.expr is None:
            continue
        steps = analyze(r, info, world).steps
        n.append(len(steps))
        repeated += len(steps) - len(set(steps))
    total = sum(n)
    return {"mean_steps": float(np.mean(n)) if n else float("nan"),
            "repeated_step_rate": repeated / total if total else float("nan")}
