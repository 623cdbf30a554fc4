"""A reward source named by a string, parsed once: what pays a policy or ranks best-of-n samples.

Forms: ``gold`` (the world's gold reward, the labelled oracle arm), ``oracle:<preset>`` (a labeler preset's utility),
``prm:<form>`` (a process / outcome reward model's per-token rewards) and reward-model names joined by ``+``
(``rm_a`` one RM of the rm stage, ``rm_a+rm_b`` their ensemble mean).
"""

from __future__ import annotations

from dataclasses import dataclass

ORACLE_PREFIX = "oracle:"  # "oracle:<preset>": that labeler preset's utility
PRM_PREFIX = "prm:"  # "prm:<form>": a prm-stage model's per-token rewards
KINDS = ("gold", "oracle", "prm", "rm")


@dataclass(frozen=True)
class RewardSpec:
    """A parsed reward string: ``kind`` (one of ``KINDS``), ``arg`` (the oracle preset or prm form, else empty)
    and ``members`` (the RM names, in order; empty unless ``kind == "rm"``)."""

    text: str
    kind: str
    arg: str = ""
    members: tuple[str, ...] = ()

    @classmethod
    def parse(cls, text: str) -> RewardSpec:
        """The spec of ``text``; a ValueError for an empty name or an empty ensemble member."""
        if text == "gold":
            return cls(text, "gold")
        for prefix, kind in ((ORACLE_PREFIX, "oracle"), (PRM_PREFIX, "prm")):
            if text.startswith(prefix):
                return cls(text, kind, text[len(prefix):])
        members = tuple(text.split("+"))
        if not all(members):
            raise ValueError(f"reward {text!r}: an RM name, names joined by '+', gold, oracle:<preset> or prm:<form>")
        return cls(text, "rm", members=members)

    @property
    def is_oracle(self) -> bool:
        """Paid by a labelled oracle (gold or a labeler's utility): no learned model in the loop."""
        return self.kind in ("gold", "oracle")
