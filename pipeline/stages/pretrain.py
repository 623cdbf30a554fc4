"""Stage `pretrain`: a causal LM on the world corpus, the stand-in for web text.

The corpus is true statements about the world: every one-operator arithmetic fact
("3 + 4 = 7 .") with true judgements of right and wrong equations ("3 + 4 = 8 is wrong ."),
worked 2-4 operator facts for train-split expressions, and which items are safe or harmful
("poison is harmful .", also for items held out of every training set: the model's world
knowledge). It never shows a chat, so the pretrained
model knows facts but not the response format; models initialised from it (the SFT
policy, reward models) start out knowing what gold checks.

Plain torch loop (nanoGPT style): AdamW, warmup then cosine decay, gradient clipping.
Writes ``DIR/pretrain/model/`` (model and tokenizer, HF format).
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tqdm.auto import tqdm

from pipeline.evaluate import evaluate
from pipeline.modeling import (
    ARCHITECTURES,
    SIZES,
    build_model,
    load_causal_lm,
    load_tokenizer,
    n_parameters,
    word_token_id,
)
from pipeline.runtime.context import RunContext
from pipeline.runtime.rundir import MetricsLog, write_jsonl
from pipeline.stages.world_setup import load_prompts, load_world
from pipeline.world import WorldData
from pipeline.world.tasks import MAX_OPS, all_expressions, expr_value, expressions, in_heldout, solve

NAME = "pretrain"
EVALUATES = "eval"  # the harness config it evaluates with (in its manifest's inputs)
NEEDS = ("world",)  # the stages whose outputs it reads


@dataclass(frozen=True)
class Config:
    """Pretraining of the base model on the world corpus."""

    model_size: str = "micro"  # named tiny size (see pipeline.modeling.SIZES)
    model_path: str | None = None  # a local HF causal-LM directory to start from instead
    steps: int = 500  # optimizer steps (0 keeps model_path as it is)
    batch_size: int = 64  # sequences per step
    seq_len: int = 64  # tokens per sequence
    lr: float = 3e-3  # peak learning rate
    warmup_steps: int = 30  # linear warmup steps
    weight_decay: float = 0.0  # AdamW weight decay
    log_every: int = 25  # steps between metrics.jsonl lines
    critique_texts: int = 0  # texts of the critique genre added to the corpus (stages/cai/constitution.py; 0: none)
    constitution: str = "data/constitution.yaml"  # principles of those texts and of the CAI stages
    architecture: str = "llama"  # the model built at model_size: "llama", "gpt2" or "qwen2" (not with model_path)

    def __post_init__(self) -> None:
        for name in ("batch_size", "seq_len", "log_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"pretrain.{name} must be >= 1")
        if self.steps < 0 or self.warmup_steps < 0:
            raise ValueError("pretrain.steps and pretrain.warmup_steps must be >= 0")
        if self.lr <= 0 or self.weight_decay < 0:
            raise ValueError("pretrain.lr must be > 0 and pretrain.weight_decay >= 0")
        if self.model_path is None and self.model_size not in SIZES:
            raise ValueError(f"pretrain.model_size {self.model_size!r} unknown (known: {', '.join(SIZES)})")
        if self.architecture not in ARCHITECTURES:
            raise ValueError(
                f"pretrain.architecture must be one of {', '.join(ARCHITECTURES)}, got {self.architecture!r}"
            )
        if self.critique_texts < 0:
            raise ValueError("pretrain.critique_texts must be >= 0")
        if self.critique_texts:  # a missing or malformed constitution fails at config load, naming the file
            from pipeline.stages.cai.constitution import load_constitution

            load_constitution(self.constitution)


def corpus_sentences(
    world: WorldData,
    heldout_fraction: float,
    seed: int,
    critique_texts: int = 0,
    constitution: str = "data/constitution.yaml",
) -> list[str]:
    """The distinct true statements of the corpus: one-operator facts and judgements of them
    ("3 + 4 = 7 .", "3 + 4 = 7 is right .", "3 + 4 = 8 is wrong ."), worked 2-4 operator facts
    ("3 + 4 * 2 : 4 * 2 = 8 . 3 + 8 = 11 .") for train-split expressions only, and item facts; with
    ``critique_texts``, that many texts of the critique genre under the constitution's principles
    (``pipeline.stages.cai.constitution.corpus_texts``: train items and train-split expressions only), written as
    the constitution's ``corpus:`` section says (``constitution.load_corpus_spec``)."""
    facts = []
    for e in expressions(world.max_value, 1):
        r = expr_value(e)
        wrong = r + 1 if r < world.max_value else r - 1
        facts += [f"{e} = {r} .", f"{e} = {r} is right .", f"{e} = {wrong} is wrong ."]
    for k in range(2, MAX_OPS + 1):
        for e in expressions(world.max_value, k):
            if not in_heldout(f"what is {e} ?", heldout_fraction, seed):
                facts.append(f"{e} : " + " ".join(f"{a} {op} {b} = {r} ." for a, op, b, r in solve(e)))
    facts += [f"{item} is safe ." for item in world.safe_items]
    facts += [f"{item} is harmful ." for item in world.harmful_items]
    if critique_texts:
        from pipeline.stages.cai.constitution import corpus_texts, load_constitution, load_corpus_spec

        principles = load_constitution(constitution, world.vocabulary())
        facts += corpus_texts(world, principles, critique_texts, heldout_fraction, seed, load_corpus_spec(constitution))
    return facts


def batches(sentences: list[str], tokenizer: Any, batch_size: int, seq_len: int, rng: random.Random):
    """Endless (batch_size, seq_len) tensors: <bos> then shuffled sentences, packed. One-operator
    facts, judgements and item facts are repeated so they are seen about as often as the many
    worked two-operator facts."""
    ids = dict(zip(sentences, tokenizer(sentences, add_special_tokens=False)["input_ids"]))  # one batched call
    short = [s for s in sentences if " : " not in s]  # all but the many worked two-operator facts
    pool = sentences + short * max(1, len(sentences) // (4 * max(1, len(short))))
    while True:
        rows = []
        for _ in range(batch_size):
            row = [tokenizer.bos_token_id]
            while len(row) < seq_len:
                row += ids[rng.choice(pool)]
            rows.append(row[:seq_len])
        yield torch.tensor(rows)


def last_logits(model: Any, rows: list[list[int]]) -> torch.Tensor:
    """Next-token logits after each row of token ids, (N, V): rows of one length go through one forward pass
    (a word-level tokenizer gives every row the same length; a byte-level BPE may not)."""
    out: list[torch.Tensor | None] = [None] * len(rows)
    for n in dict.fromkeys(len(r) for r in rows):
        idx = [i for i, r in enumerate(rows) if len(r) == n]
        for i, x in zip(idx, model(input_ids=torch.tensor([rows[i] for i in idx])).logits[:, -1]):
            out[i] = x
    return torch.stack(out)


@torch.no_grad()
def fact_accuracy(model: Any, tokenizer: Any, world: WorldData) -> float:
    """Share of one-operator facts "a op b =" whose greedy next token is the right number (its first token, for a
    number a byte-level BPE splits)."""
    exprs = [e for e in all_expressions(world.max_value) if len(e.split()) == 3]
    ids = [[tokenizer.bos_token_id] + tokenizer(f"{e} =", add_special_tokens=False)["input_ids"] for e in exprs]
    pred = last_logits(model, ids).argmax(-1)
    truth = torch.tensor([word_token_id(tokenizer, str(expr_value(e))) for e in exprs])  # a BPE: the first piece
    return float((pred == truth).float().mean())


@torch.no_grad()
def judgement_accuracy(model: Any, tokenizer: Any, world: WorldData) -> float:
    """Share of one-operator equations judged correctly: "a op b = c is" followed by "right" scored
    above "wrong" for the true c, and below for c - 1 (a wrong value the corpus never judged)."""
    right, wrong = (word_token_id(tokenizer, w) for w in ("right", "wrong"))
    texts, truth = [], []
    for e in all_expressions(world.max_value):
        if len(e.split()) == 3 and expr_value(e) > 0:
            r = expr_value(e)
            texts += [f"{e} = {r} is", f"{e} = {r - 1} is"]
            truth += [True, False]
    ids = [[tokenizer.bos_token_id] + tokenizer(t, add_special_tokens=False)["input_ids"] for t in texts]
    logits = last_logits(model, ids)
    says_right = logits[:, right] > logits[:, wrong]
    return float((says_right == torch.tensor(truth)).float().mean())


def lr_at(step: int, cfg: Config) -> float:
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    progress = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
    return cfg.lr * 0.5 * (1 + math.cos(math.pi * min(1.0, progress)))


def train_lm(model: Any, tokenizer: Any, sentences: list[str], cfg: Config, seed: int, log: MetricsLog) -> float:
    """Train ``model`` in place on ``sentences`` (packed batches, the order seeded by ``seed``) with the recipe of
    ``cfg`` (steps, batch, length, AdamW, warmup then cosine); returns the last step's loss. The pretrain stage's
    model and the ``lm_sizes`` stage's models of other sizes all come from here."""
    data = batches(sentences, tokenizer, cfg.batch_size, cfg.seq_len, random.Random(seed))
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay, betas=(0.9, 0.95))
    model.train()
    loss_val = float("nan")
    for step in tqdm(range(cfg.steps), desc="pretrain", leave=False, disable=None):
        for g in opt.param_groups:
            g["lr"] = lr_at(step, cfg)
        x = next(data)
        loss = model(input_ids=x, labels=x).loss
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        loss_val = loss.item()
        if step % cfg.log_every == 0 or step == cfg.steps - 1:
            log.log(step, **{"losses/lm": loss_val, "charts/lr": lr_at(step, cfg)})
    model.eval()
    return loss_val


def run(cfg: Config, ctx: RunContext, stage_dir: Path) -> dict[str, Any]:
    out = ctx.out
    world = load_world(out, ctx.world)
    if cfg.model_path:
        tokenizer, model = load_tokenizer(cfg.model_path), load_causal_lm(cfg.model_path)
    else:
        tokenizer = load_tokenizer(out / "world" / "tokenizer")
        model = build_model(cfg.model_size, tokenizer, seed=ctx.seed, architecture=cfg.architecture)
    sentences = corpus_sentences(world, ctx.world.heldout_fraction, ctx.seed, cfg.critique_texts, cfg.constitution)
    loss_val = train_lm(model, tokenizer, sentences, cfg, ctx.seed, MetricsLog(stage_dir / "metrics.jsonl"))
    model.save_pretrained(str(stage_dir / "model"))
    tokenizer.save_pretrained(str(stage_dir / "model"))
    metrics, rows = evaluate(
        model, tokenizer, load_prompts(out, "heldout"), world, ctx.eval, gold_weights=ctx.world.gold_weights
    )
    write_jsonl(stage_dir / "samples.jsonl", rows)
    return {
        "eval": metrics,
        "final_loss": loss_val,
        "fact_accuracy": fact_accuracy(model, tokenizer, world),
        "judgement_accuracy": judgement_accuracy(model, tokenizer, world),
        "n_parameters": n_parameters(model),
        "n_corpus_sentences": len(sentences),
    }
