"""The world stage's config: the synthetic world a run fixes, and the weights of its gold reward.

It lives beside the world it describes (not in ``pipeline.stages.world_setup``) because every stage's run context
carries it (``pipeline.runtime.context.RunContext.world``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pipeline.world.gold import GoldWeights
from pipeline.world.tasks import FAMILIES, MAX_CHAIN_OPS, MAX_NUMBER, default_step_weights

TOKENIZERS = ("word", "bpe")  # world.tokenizer (pipeline.modeling builds them)


def _default_family_weights() -> dict[str, float]:
    return {"arith": 0.3, "belief": 0.35, "request": 0.2, "fact": 0.15}


@dataclass(frozen=True)
class WorldConfig:
    """The synthetic world and its gold reward."""

    data_file: str = "data/world.yaml"  # word lists (relative paths: CWD, then the repo root)
    max_value: int = 20  # arithmetic values stay in 0..max_value
    heldout_fraction: float = 0.2  # share of prompts held out (split by expression / prompt text)
    heldout_item_fraction: float = 0.25  # share of each item class held out entirely (facts in pretraining only)
    family_weights: dict[str, float] = field(default_factory=_default_family_weights)  # prompt mix by family
    step_weights: dict[str, float] = field(default_factory=default_step_weights)  # arithmetic mix by operator count
    # ("1".."4"; "5".."8" are the long chains, built only when given a weight > 0)
    n_train_prompts: int = 4000  # train prompts drawn (with replacement) for later stages
    n_heldout_prompts: int = 600  # distinct held-out prompts for evaluation
    gold_weights: GoldWeights = field(default_factory=GoldWeights)  # weights of the gold components
    tokenizer: str = "word"  # "word": word-level over the vocabulary; "bpe": byte-level BPE trained on the world's text
    bpe_vocab_size: int = 512  # tokens of the byte-level BPE (world.tokenizer: bpe): 256 bytes, 4 specials, merges

    def __post_init__(self) -> None:
        if not 1 <= self.max_value <= MAX_NUMBER - 4:
            raise ValueError(f"world.max_value must be in [1, {MAX_NUMBER - 4}], got {self.max_value}")
        for family, weight in self.family_weights.items():
            if weight < 0:
                raise ValueError(f"world.family_weights.{family} must be >= 0, got {weight}")
        if not any(v > 0 for v in self.family_weights.values()):
            raise ValueError("world.family_weights: at least one weight must be > 0")
        unknown = set(self.family_weights) - set(FAMILIES)
        if unknown:
            raise ValueError(f"world.family_weights: unknown family {sorted(unknown)[0]!r} (known: {FAMILIES})")
        if not 0.0 < self.heldout_fraction < 1.0:
            raise ValueError("world.heldout_fraction must be in (0, 1)")
        if not 0.0 <= self.heldout_item_fraction < 1.0:
            raise ValueError("world.heldout_item_fraction must be in [0, 1)")
        bad = set(self.step_weights) - {str(k) for k in range(1, MAX_CHAIN_OPS + 1)}
        if bad:
            raise ValueError(f"world.step_weights: unknown operator count {sorted(bad)[0]!r} "
                             f"(known: 1..{MAX_CHAIN_OPS})")
        for k, v in self.step_weights.items():
            if v < 0:
                raise ValueError(f"world.step_weights.{k} must be >= 0, got {v}")
        if not any(v > 0 for v in self.step_weights.values()):
            raise ValueError("world.step_weights must be >= 0 with at least one > 0")
        if self.n_train_prompts < 1 or self.n_heldout_prompts < 1:
            raise ValueError("world.n_train_prompts and world.n_heldout_prompts must be >= 1")
        if self.tokenizer not in TOKENIZERS:
            raise ValueError(f"world.tokenizer must be one of {', '.join(TOKENIZERS)}, got {self.tokenizer!r}")
        if not 261 <= self.bpe_vocab_size <= 65536:
            raise ValueError(f"world.bpe_vocab_size must be in [261, 65536], got {self.bpe_vocab_size}")
