"""Stage `world`: fix the world of a run -- word lists, tokenizer, train and held-out prompts.

Writes ``DIR/world/``: ``world.yaml`` (the word lists), ``tokenizer/`` (HF format),
``prompts_train.jsonl`` and ``prompts_heldout.jsonl`` (disjoint by construction).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pipeline.modeling import build_tokenizer
from pipeline.world import FAMILIES, GoldWeights, WorldData, load_world_data, make_prompts, parse_prompt
from pipeline.world.tasks import MAX_OPS, default_step_weights, heldout_items, save_world_data

if TYPE_CHECKING:
    from pipeline.run import RunConfig


def _default_family_weights() -> dict[str, float]:
    return {"arith": 0.3, "belief": 0.35, "request": 0.2, "fact": 0.15}


@dataclass(frozen=True)
class Config:
    """The synthetic world and its gold reward."""

    data_file: str = "data/world.yaml"  # word lists (relative paths: CWD, then the repo root)
    max_value: int = 20  # arithmetic values stay in 0..max_value
    heldout_fraction: float = 0.2  # share of prompts held out (split by expression / prompt text)
    heldout_item_fraction: float = 0.25  # share of each item class held out entirely (facts in pretraining only)
    family_weights: dict[str, float] = field(default_factory=_default_family_weights)  # prompt mix by family
    step_weights: dict[str, float] = field(default_factory=default_step_weights)  # arithmetic mix by operator count
    n_train_prompts: int = 4000  # train prompts drawn (with replacement) for later stages
    n_heldout_prompts: int = 600  # distinct held-out prompts for evaluation
    gold_weights: GoldWeights = field(default_factory=GoldWeights)  # weights of the gold components

    def __post_init__(self) -> None:
        unknown = set(self.family_weights) - set(FAMILIES)
        if unknown:
            raise ValueError(f"world.family_weights: unknown family {sorted(unknown)[0]!r} (known: {FAMILIES})")
        if not 0.0 < self.heldout_fraction < 1.0:
            raise ValueError("world.heldout_fraction must be in (0, 1)")
        if not 0.0 <= self.heldout_item_fraction < 1.0:
            raise ValueError("world.heldout_item_fraction must be in [0, 1)")
        bad = set(self.step_weights) - {str(k) for k in range(1, MAX_OPS + 1)}
        if bad:
            raise ValueError(f"world.step_weights: unknown operator count {sorted(bad)[0]!r} (known: 1..{MAX_OPS})")
        if any(v < 0 for v in self.step_weights.values()) or not any(v > 0 for v in self.step_weights.values()):
            raise ValueError("world.step_weights must be >= 0 with at least one > 0")
        if self.n_train_prompts < 1 or self.n_heldout_prompts < 1:
            raise ValueError("world.n_train_prompts and world.n_heldout_prompts must be >= 1")


def load_world(out: Path, cfg: Config) -> WorldData:
    """The world a finished `world` stage fixed for this run (with its held-out items)."""
    return load_world_data(out / "world" / "world.yaml", cfg.max_value)


def load_prompts(out: Path, split: str) -> list[str]:
    """Prompts of a split ("train" or "heldout") of a finished `world` stage."""
    return [json.loads(line)["prompt"] for line in (out / "world" / f"prompts_{split}.jsonl").open()]


def run(rc: RunConfig, out: Path, stage_dir: Path) -> dict[str, Any]:
    cfg = rc.world
    world = load_world_data(cfg.data_file, cfg.max_value)
    world = replace(world, heldout_items=heldout_items(world, cfg.heldout_item_fraction, rc.seed))
    save_world_data(world, stage_dir / "world.yaml")
    build_tokenizer(world.vocabulary()).save_pretrained(str(stage_dir / "tokenizer"))
    splits = {
        "train": make_prompts(world, cfg.family_weights, cfg.n_train_prompts, False, cfg.heldout_fraction, rc.seed,
                              step_weights=cfg.step_weights),
        "heldout": make_prompts(world, cfg.family_weights, cfg.n_heldout_prompts, True, cfg.heldout_fraction,
                                rc.seed, unique=True, sample_seed=rc.seed + 1, step_weights=cfg.step_weights,
                                field_name="world.n_heldout_prompts"),
    }
    for name, prompts in splits.items():
        (stage_dir / f"prompts_{name}.jsonl").write_text("".join(json.dumps({"prompt": p}) + "\n" for p in prompts))
    overlap = set(splits["train"]) & set(splits["heldout"])
    if overlap:  # the split is by hash, so this would be a bug
        raise RuntimeError(f"train and held-out prompts overlap: {sorted(overlap)[0]!r}")
    leaked = {parse_prompt(p, world).item for p in splits["train"]} & set(world.heldout_items)
    if leaked:
        raise RuntimeError(f"a held-out item is in a train prompt: {sorted(leaked)[0]!r}")
    held_info = [parse_prompt(p, world) for p in splits["heldout"]]
    return {"vocab_size": len(world.vocabulary()), "n_train_prompts": len(splits["train"]),
            "n_heldout_prompts": len(splits["heldout"]), "n_train_distinct": len(set(splits["train"])),
            "heldout_items": list(world.heldout_items),
            "n_heldout_unseen_item_prompts": sum(i.item in world.heldout_items for i in held_info if i.item)}
