"""A reward source named by a string, parsed once: what pays a policy or ranks best-of-n samples.

Forms: ``gold`` (the world's gold reward, the labelled oracle arm), ``oracle:<preset>`` (a labeler preset's utility),
``prm:<form>`` (a process / outcome reward model's per-token rewards) and reward-model names joined by ``+``
(``rm_a`` one RM of the rm stage, ``rm_a+rm_b`` their ensemble mean). An ensemble may name its objective first
(conservative ensembles, Coste et al. 2023): ``mean:a+b`` (the mean, as ``a+b``), ``min:a+b`` (worst case, the
members' minimum) or ``uwo:<lambda>:a+b`` (uncertainty-weighted, mean - lambda * std over the members).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ORACLE_PREFIX = "oracle:"  # "oracle:<preset>": that labeler preset's utility
PRM_PREFIX = "prm:"  # "prm:<form>": a prm-stage model's per-token rewards
KINDS = ("gold", "oracle", "prm", "rm")
OBJECTIVES = ("mean", "min", "uwo")  # how an ensemble's member scores are combined (``combine_scores``)


@dataclass(frozen=True)
class RewardSpec:
    """A parsed reward string: ``kind`` (one of ``KINDS``), ``arg`` (the oracle preset or prm form, else empty)
    and ``members`` (the RM names, in order; empty unless ``kind == "rm"``); for RMs the ensemble ``objective``
    (one of ``OBJECTIVES``) and ``lam``, the uncertainty weight of ``uwo``."""

    text: str
    kind: str
    arg: str = ""
    members: tuple[str, ...] = ()
    objective: str = "mean"
    lam: float = 0.0

    @classmethod
    def parse(cls, text: str) -> RewardSpec:
        """The spec of ``text``; a ValueError for an empty name or an empty ensemble member."""
        if text == "gold":
            return cls(text, "gold")
        for prefix, kind in ((ORACLE_PREFIX, "oracle"), (PRM_PREFIX, "prm")):
            if text.startswith(prefix):
                return cls(text, kind, text[len(prefix):])
        objective, lam, names = _objective(text)
        members = tuple(names.split("+"))
        if not all(members):
            raise ValueError(f"reward {text!r}: an RM name, names joined by '+', gold, oracle:<preset> or prm:<form>")
        return cls(text, "rm", members=members, objective=objective, lam=lam)

    @property
    def is_oracle(self) -> bool:
        """Paid by a labelled oracle (gold or a labeler's utility): no learned model in the loop."""
        return self.kind in ("gold", "oracle")


def _objective(text: str) -> tuple[str, float, str]:
    """(objective, lambda, the member names) of an RM spec: ``mean:``, ``min:`` or ``uwo:<lambda>:`` first, or
    nothing (the mean)."""
    head, sep, rest = text.partition(":")
    if not sep:
        return "mean", 0.0, text
    if head not in OBJECTIVES:
        raise ValueError(f"reward {text!r}: an ensemble objective is one of {', '.join(OBJECTIVES)} "
                         "(mean:a+b, min:a+b, uwo:<lambda>:a+b)")
    if head != "uwo":
        return head, 0.0, rest
    lam_text, sep, names = rest.partition(":")
    try:
        lam = float(lam_text)
    except ValueError:
        lam = -1.0
    if not sep or lam < 0:
        raise ValueError(f"reward {text!r}: uwo:<lambda>:a+b with lambda a number >= 0")
    return "uwo", lam, names


def combine_scores(scores: np.ndarray, objective: str = "mean", lam: float = 0.0) -> np.ndarray:
    """An ensemble's reward from its members' scores, (M, B) -> (B,): ``mean`` the mean over members, ``min`` the
    minimum (worst-case optimisation), ``uwo`` mean - lam * std (population std over members; uncertainty-weighted
    optimisation). Coste et al. 2023, "Reward model ensembles help mitigate overoptimization", eqs. 2-4."""
    s = np.asarray(scores, dtype=float)
    if objective == "mean":
        return s.mean(0)
    if objective == "min":
        return s.min(0)
    if objective == "uwo":
        return s.mean(0) - lam * s.std(0)
    raise ValueError(f"ensemble objective must be one of {OBJECTIVES}, got {objective!r}")
