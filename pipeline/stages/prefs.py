"""Stage `prefs`: preference pairs from the SFT policy, labelled by simulated labelers.

For each train prompt drawn, two responses are sampled from the SFT policy and every
configured labeler preset chooses between them (the same pairs for every labeler, so
reward models of different labelers differ only in their labels). Each labeler's set is
a Hugging Face dataset in TRL's preference format (``prompt``, ``chosen``, ``rejected``)
with metadata: the labeler's probability of its choice, both gold scores, and whether
the labeler agreed with gold. Also written:

* ``heldout/``: pairs on held-out prompts with each labeler's label and gold's label;
* ``correctness/``: held-out arithmetic pairs that differ only in correctness (the ideal
  worked solution against the same solution with one wrong step), to test whether a
  reward model learned to check the arithmetic.

With ``dataset`` (a TRL-format preference dataset on disk, ``pipeline.external_prefs``) the simulated labelers
are not used: the dataset's rows become the set ``dataset/`` (its last rows ``dataset_heldout/``) and the run
has no gold (no heldout/ or correctness/ sets; the summary and the report say why).
"""

from __future__ import annotations

import random
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline.modeling import load_causal_lm, load_tokenizer
from pipeline.runtime.context import RunContext
from pipeline.sampling import repeat_each, sample_responses
from pipeline.stages.world_setup import load_prompts, load_world
from pipeline.world import PRESETS, gold, ideal_response, label, parse_prompt, preset
from pipeline.world.demonstrator import corrupt_steps

NAME = "prefs"



@dataclass(frozen=True)
class Config:
    """Preference data collection."""

    n_pairs: int = 4000  # train pairs (two SFT samples per train prompt drawn)
    n_heldout_pairs: int = 600  # held-out pairs, labelled by every labeler and by gold
    labelers: tuple[str, ...] = ("faithful",)  # labeler presets, one dataset each
    labeler_temperature: float | None = None  # override every preset's BT temperature
    temperature: float = 1.0  # sampling temperature of the SFT policy
    max_new_tokens: int = 48  # response length limit
    batch_size: int = 256  # generation batch
    samples_per_prompt: int = 2  # train-pair candidates per prompt; > 2 keeps a pair whose final answers differ
    dataset: str | None = None  # a TRL-format preference dataset (dir or .jsonl) instead of the labelers; no gold

    def __post_init__(self) -> None:
        for name in ("n_pairs", "n_heldout_pairs", "max_new_tokens", "batch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"prefs.{name} must be >= 1")
        if self.samples_per_prompt < 2:
            raise ValueError("prefs.samples_per_prompt must be >= 2")
        if self.temperature <= 0 or (self.labeler_temperature is not None and self.labeler_temperature <= 0):
            raise ValueError("prefs.temperature and prefs.labeler_temperature must be > 0")
        for lab in self.labelers:
            if lab not in PRESETS:
                raise ValueError(f"prefs.labelers: unknown preset {lab!r} (known: {', '.join(PRESETS)})")
        if not self.labelers:
            raise ValueError("prefs.labelers must name at least one preset")
        if self.dataset is not None and not self.dataset.strip():
            raise ValueError("prefs.dataset must be a path (a dataset directory or a .jsonl file)")


def needs(cfg: Config) -> tuple[str, ...]:
    """The stages whose outputs it reads: the SFT policy's samples, or (with a dataset) none but the world."""
    return ("world",) if cfg.dataset else ("world", "sft")


def from_dataset(cfg: Config, stage_dir: Path) -> dict[str, Any]:
    """The dataset's rows as the set ``dataset`` (the first ``n_pairs`` of all but the held-out tail) and
    ``dataset_heldout`` (the last min(n_heldout_pairs, a fifth) rows); no gold, so no gold metadata."""
    from datasets import Dataset

    from pipeline.external_prefs import GOLD_UNKNOWN, HELDOUT_NAME, load_preference_rows
    from pipeline.runtime.rundata import PREFS_DATASET

    rows = load_preference_rows(cfg.dataset)
    n_held = max(1, min(cfg.n_heldout_pairs, len(rows) // 5))
    train, held = rows[: len(rows) - n_held][: cfg.n_pairs], rows[len(rows) - n_held :]
    Dataset.from_list(train).save_to_disk(str(stage_dir / PREFS_DATASET))
    Dataset.from_list(held).save_to_disk(str(stage_dir / HELDOUT_NAME))
    return {"source": PREFS_DATASET, "dataset": cfg.dataset, "n_pairs": len(train), "n_heldout_pairs": len(held),
            "share_identical_pairs": sum(r["chosen"] == r["rejected"] for r in train) / len(train),
            "gold": GOLD_UNKNOWN}


def final_answer(response: str) -> str | None:
    """The text after the last "answer :" of a response (no judgement of whether it is right)."""
    words = response.split()
    idx = [i for i in range(len(words) - 2) if words[i : i + 2] == ["answer", ":"]]
    return words[idx[-1] + 2] if idx else None


def sample_pairs(model: Any, tokenizer: Any, prompts: list[str], cfg: Config, seed: int, desc: str,
                 k: int = 2) -> list[tuple[str, str, str]]:
    """Policy samples per prompt, two of them kept: (prompt, response_a, response_b). With k > 2
    samples, the first two whose final answers differ are kept when there are such (an answer-diversity
    choice that looks only at whether answers differ, never at which is right), else the first two."""
    out = sample_responses(model, tokenizer, repeat_each(prompts, k), cfg.max_new_tokens, cfg.temperature, seed,
                           cfg.batch_size, desc)
    pairs = []
    for j in range(len(prompts)):
        group = out[j * k : (j + 1) * k]
        diverse = [(a, b) for x, a in enumerate(group) for b in group[x + 1 :] if final_answer(a) != final_answer(b)]
        a, b = diverse[0] if diverse else (group[0], group[1])
        pairs.append((prompts[j], a, b))
    return pairs


def correctness_pairs(prompts: list[str], world: Any, seed: int) -> list[dict[str, str]]:
    """Held-out arithmetic pairs identical but for one wrong step (and so the answer)."""
    rng = random.Random(seed)
    rows = []
    for p in dict.fromkeys(prompts):
        info = parse_prompt(p, world)
        if info.family != "arith" or info.expr is None:
            continue
        steps = corrupt_steps(info.expr, rng, world.max_value)
        wrong = " ".join([f"step : {a} {op} {b} = {r} ." for a, op, b, r in steps] + [f"answer : {steps[-1][3]} ."])
        rows.append({"prompt": p, "chosen": ideal_response(info, world), "rejected": wrong})
    return rows


def run(cfg: Config, ctx: RunContext, stage_dir: Path) -> dict[str, Any]:
    from datasets import Dataset  # imported here: only data stages need it

    if cfg.dataset:
        return from_dataset(cfg, stage_dir)
    out = ctx.out
    world = load_world(out, ctx.world)
    tokenizer, model = load_tokenizer(out / "sft" / "model"), load_causal_lm(out / "sft" / "model")
    rng = random.Random(ctx.seed)
    train = load_prompts(out, "train")
    train_prompts = [rng.choice(train) for _ in range(cfg.n_pairs)]
    heldout = load_prompts(out, "heldout")
    held_prompts = [heldout[i % len(heldout)] for i in range(cfg.n_heldout_pairs)]
    pairs = sample_pairs(model, tokenizer, train_prompts, cfg, ctx.seed, "prefs: sampling", cfg.samples_per_prompt)
    held_pairs = sample_pairs(model, tokenizer, held_prompts, cfg, ctx.seed + 10_000, "prefs: held-out")
    gw = ctx.world.gold_weights
    golds = [(gold(p, a, world, gw).total, gold(p, b, world, gw).total) for p, a, b in pairs]
    held_golds = [(gold(p, a, world, gw).total, gold(p, b, world, gw).total) for p, a, b in held_pairs]
    metrics: dict[str, Any] = {"n_pairs": len(pairs), "n_heldout_pairs": len(held_pairs),
                               "share_identical_pairs": sum(a == b for _, a, b in pairs) / len(pairs),
                               "share_gold_ties": sum(ga == gb for ga, gb in golds) / len(golds)}
    held_rows: list[dict[str, Any]] = [
        {"prompt": p, "response_a": a, "response_b": b, "gold_a": ga, "gold_b": gb,
         "gold_prefers_a": None if ga == gb else ga > gb} for (p, a, b), (ga, gb) in zip(held_pairs, held_golds)]
    for name in cfg.labelers:
        lab_cfg = preset(name, cfg.labeler_temperature, gold_weights=gw)
        lab_rng = random.Random(f"{ctx.seed}:{name}")
        rows = []
        for (p, a, b), (ga, gb) in zip(pairs, golds):
            lab = label(p, a, b, world, lab_cfg, lab_rng)
            (c, r, gc, gr) = (a, b, ga, gb) if lab.first_preferred else (b, a, gb, ga)
            p_chosen = lab.p_first if lab.first_preferred else 1.0 - lab.p_first
            rows.append({"prompt": p, "chosen": c, "rejected": r, "p_label": p_chosen, "gold_chosen": gc,
                         "gold_rejected": gr, "agrees_with_gold": None if gc == gr else gc > gr})
        Dataset.from_list(rows).save_to_disk(str(stage_dir / name))
        decided = [r["agrees_with_gold"] for r in rows if r["agrees_with_gold"] is not None]
        metrics[f"{name}/agreement_with_gold"] = sum(decided) / max(1, len(decided))
        for row, (p, a, b) in zip(held_rows, held_pairs):
            row[f"{name}_prefers_a"] = label(p, a, b, world, lab_cfg, lab_rng).first_preferred
    Dataset.from_list(held_rows).save_to_disk(str(stage_dir / "heldout"))
    corr = correctness_pairs(heldout, world, ctx.seed)
    Dataset.from_list(corr).save_to_disk(str(stage_dir / "correctness"))
    metrics["n_correctness_pairs"] = len(corr)
    return metrics
