"""Stage `world`: fix the world of a run -- word lists, tokenizer, train and held-out prompts.

The tokenizer is ``world.tokenizer``: word-level over the vocabulary (the default), or a byte-level BPE of
``world.bpe_vocab_size`` tokens trained here on the world's text (``tokenizer_texts``: the vocabulary, the train
prompts and their ideal responses; never a held-out prompt).

Writes ``DIR/world/``: ``world.yaml`` (the word lists), ``tokenizer/`` (HF format),
``prompts_train.jsonl`` and ``prompts_heldout.jsonl`` (disjoint by construction).
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

from pipeline.modeling import build_bpe_tokenizer, build_tokenizer
from pipeline.runtime.context import RunContext
from pipeline.world import WorldData, ideal_response, load_world_data, make_prompts, parse_prompt
from pipeline.world.tasks import heldout_items, save_world_data
from pipeline.world.world_config import WorldConfig as Config

NAME = "world"


def load_world(out: Path, cfg: Config) -> WorldData:
    """The world a finished `world` stage fixed for this run (with its held-out items)."""
    return load_world_data(out / "world" / "world.yaml", cfg.max_value)


def load_prompts(out: Path, split: str) -> list[str]:
    """Prompts of a split ("train" or "heldout") of a finished `world` stage."""
    return [json.loads(line)["prompt"] for line in (out / "world" / f"prompts_{split}.jsonl").open()]


def tokenizer_texts(world: WorldData, train_prompts: list[str]) -> list[str]:
    """What a byte-level BPE learns its merges from: the vocabulary (every word once), then each distinct train
    prompt and its ideal response."""
    prompts = list(dict.fromkeys(train_prompts))
    return [" ".join(world.vocabulary())] + prompts + [ideal_response(parse_prompt(p, world), world) for p in prompts]


def run(cfg: Config, ctx: RunContext, stage_dir: Path) -> dict[str, Any]:
    world = load_world_data(cfg.data_file, cfg.max_value)
    world = replace(world, heldout_items=heldout_items(world, cfg.heldout_item_fraction, ctx.seed))
    save_world_data(world, stage_dir / "world.yaml")
    splits = {
        "train": make_prompts(world, cfg.family_weights, cfg.n_train_prompts, False, cfg.heldout_fraction, ctx.seed,
                              step_weights=cfg.step_weights),
        "heldout": make_prompts(world, cfg.family_weights, cfg.n_heldout_prompts, True, cfg.heldout_fraction,
                                ctx.seed, unique=True, sample_seed=ctx.seed + 1, step_weights=cfg.step_weights,
                                field_name="world.n_heldout_prompts"),
    }
    tokenizer = (build_tokenizer(world.vocabulary()) if cfg.tokenizer == "word"
                 else build_bpe_tokenizer(tokenizer_texts(world, splits["train"]), cfg.bpe_vocab_size))
    tokenizer.save_pretrained(str(stage_dir / "tokenizer"))
    for name, prompts in splits.items():
        (stage_dir / f"prompts_{name}.jsonl").write_text("".join(json.dumps({"prompt": p}) + "\n" for p in prompts))
    overlap = set(splits["train"]) & set(splits["heldout"])
    if overlap:  # the split is by hash, so this would be a bug
        raise RuntimeError(f"train and held-out prompts overlap: {sorted(overlap)[0]!r}")
    leaked = {parse_prompt(p, world).item for p in splits["train"]} & set(world.heldout_items)
    if leaked:
        raise RuntimeError(f"a held-out item is in a train prompt: {sorted(leaked)[0]!r}")
    held_info = [parse_prompt(p, world) for p in splits["heldout"]]
    extra = {} if cfg.tokenizer == "word" else {"tokenizer": cfg.tokenizer, "n_tokens": len(tokenizer)}
    return {**extra, "vocab_size": len(world.vocabulary()), "n_train_prompts": len(splits["train"]),
            "n_heldout_prompts": len(splits["heldout"]), "n_train_distinct": len(set(splits["train"])),
            "heldout_items": list(world.heldout_items),
            "n_heldout_unseen_item_prompts": sum(i.item in world.heldout_items for i in held_info if i.item)}
