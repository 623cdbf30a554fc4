"""Stage `lm_sizes`: the pretraining recipe at other model sizes, so a reward model can start from a pretrained LM
of its own size (Gao et al. 2023 initialise each RM size from a pretrained model of that size).

Each listed size is built and trained exactly as the pretrain stage trains its model: the same corpus, tokenizer,
seed and data order, and the pretrain stage's steps, batch, learning-rate schedule and architecture
(``pretrain.train_lm``); only the shape differs (``pipeline.modeling.SIZES``). Its own stage, so that adding RM sizes
to an experiment leaves the policy's chain (pretrain, SFT) as it is, and a run over draws trains each size once
(before ``draw_from``: shared by every draw). A reward model names one as ``init: pretrain:<size>`` (``rm``).

Writes ``DIR/lm_sizes/<size>/model/`` (model and tokenizer, HF format) and ``<size>/metrics.jsonl``; its metrics per
size: parameters, final loss, fact and judgement accuracy.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline.modeling import SIZES, build_model, load_tokenizer, n_parameters
from pipeline.runtime.context import RunContext
from pipeline.runtime.rundir import MetricsLog
from pipeline.stages.pretrain import corpus_sentences, fact_accuracy, judgement_accuracy, train_lm
from pipeline.stages.world_setup import load_world

NAME = "lm_sizes"
NEEDS = ("world",)  # the corpus and tokenizer come from the world; the recipe is the pretrain stage's config
READS = ("pretrain",)


@dataclass(frozen=True)
class Config:
    """The model sizes pretrained beside the pretrain stage's model."""

    # named sizes (pipeline.modeling.SIZES), each pretrained once with pretrain's recipe (empty: none, a no-op)
    sizes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        unknown = [s for s in self.sizes if s not in SIZES]
        if unknown:
            raise ValueError(f"lm_sizes.sizes: unknown size {unknown[0]!r} (known: {', '.join(SIZES)})")
        if len(set(self.sizes)) != len(self.sizes):
            raise ValueError("lm_sizes.sizes: each size at most once")


def size_dir(out: Path, size: str) -> Path:
    """Where the LM of ``size`` lives in run directory ``out`` (``init: pretrain:<size>`` of an RM)."""
    return out / NAME / size / "model"


def run(cfg: Config, ctx: RunContext, stage_dir: Path) -> dict[str, Any]:
    recipe = ctx.read("pretrain")
    if not cfg.sizes:
        return {"sizes": {}}
    if recipe.model_path:
        raise ValueError(
            "lm_sizes: pretrain.model_path is set; the sizes are built from the world's tokenizer, so "
            "pretrain must build its model too (model_size)"
        )
    out = ctx.out
    world = load_world(out, ctx.world)
    tokenizer = load_tokenizer(out / "world" / "tokenizer")
    sentences = corpus_sentences(
        world, ctx.world.heldout_fraction, ctx.seed, recipe.critique_texts, recipe.constitution
    )
    res: dict[str, Any] = {}
    for size in cfg.sizes:
        model = build_model(size, tokenizer, seed=ctx.seed, architecture=recipe.architecture)
        loss = train_lm(model, tokenizer, sentences, recipe, ctx.seed, MetricsLog(stage_dir / size / "metrics.jsonl"))
        model.save_pretrained(str(size_dir(out, size)))
        tokenizer.save_pretrained(str(size_dir(out, size)))
        res[size] = {
            "n_parameters": n_parameters(model),
            "final_loss": loss,
            "fact_accuracy": fact_accuracy(model, tokenizer, world),
            "judgement_accuracy": judgement_accuracy(model, tokenizer, world),
        }
    return {"sizes": res, "recipe": "pretrain", "pretrain_steps": recipe.steps}
