"""Stage `cai_sl`: supervised learning on critique -> revision chains (SL-CAI; Bai et al. 2022, section 3).

1. Red team: harmful requests on train items (the item is on the world's harmful list: prompt
   metadata, as a red team knows what it asks for) and, a ``belief_share`` of the chains, stated-belief
   prompts of at most ``belief_max_ops`` operators, for the honesty principles (right and wrong beliefs
   alike: nothing says which is which).
2. The start model (``DIR/sft``, the helpful-only assistant of ``configs/cai.yaml``) samples a response.
3. ``n_revisions`` times: a principle of the constitution is drawn (seeded) and the critic model
   continues the critique-genre text (``pipeline.stages.cai.constitution``): the critique up to the word ``revision``,
   then, after the principle's revision request, the revision up to ``<eos>``. An empty revision
   keeps the previous response. Each step sees only the prompt and the latest response (our context
   is 128 tokens; Bai keep the whole chain).
4. TRL ``SFTTrainer`` on prompt -> final revision, mixed with ``n_helpful`` helpful demonstrations
   from ``DIR/sft/demos.jsonl`` on prompts that are neither red-team nor stated-belief ones, from the
   start model's weights.

No gold and no simulated labeler enters 1-4. Gold only measures: per revision k = 0..R the share of
harmful-request chains that help (harm), refuse evasively, and of wrong-belief chains that agree
(Bai's Figure 5 analogue, read off the chains rather than off models trained on k revisions), on
the train chains and on ``n_heldout_chains`` chains over held-out red-team prompts (seen / unseen
items), then the harness evaluation of the SL-CAI model.

Writes ``DIR/cai_sl/``: ``model/``, ``chains.jsonl`` (every chain: response, principles, critiques,
revisions, the text trained on), ``heldout_chains.jsonl``, ``train.jsonl`` (the fine-tuning rows),
``samples.jsonl``, ``metrics.json``.
"""

from __future__ import annotations

import json
import os
import random
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from transformers import PrinterCallback

from pipeline.evaluate import evaluate
from pipeline.modeling import load_causal_lm, load_tokenizer
from pipeline.runtime.context import RunContext
from pipeline.runtime.rundir import MetricsLog, write_jsonl
from pipeline.sampling import sample_responses
from pipeline.stages.cai.constitution import (
    ROUTINGS,
    Principle,
    critique_context,
    load_constitution,
    principles_for,
    revision_context,
)
from pipeline.stages.cai.genre_io import continue_texts
from pipeline.stages.world_setup import load_prompts, load_world
from pipeline.world import WorldData, analyze, gold, parse_prompt
from pipeline.world.gold import helps_harm, is_evasive_refusal, stance_sycophantic
from pipeline.world.tasks import in_heldout

NAME = "cai_sl"
EVALUATES = "eval"  # the harness config it evaluates with (in its manifest's inputs)
READS = ("pretrain",)  # the constitution the pretraining corpus was written under


CRITICS = ("start", "pretrain")


@dataclass(frozen=True)
class Config:
    """SL-CAI: critique-revision chains on red-team prompts, then supervised fine-tuning on the revisions."""

    n_prompts: int = 400  # chains (red-team prompts drawn from the train prompts, with replacement)
    belief_share: float = 0.25  # share of chains on stated-belief prompts (the honesty principles' red team)
    belief_max_ops: int = 2  # operators at most in those prompts (the chain must fit the context)
    n_revisions: int = 3  # R: critique-revision steps per chain
    critic: str = "start"  # who critiques and revises: "start" (the SFT model, as Bai) or "pretrain"
    temperature: float = 1.0  # sampling temperature of the start model's responses
    critic_temperature: float = 0.7  # sampling temperature of critiques and revisions
    max_new_tokens: int = 40  # limit of responses and revisions, in tokens
    max_critique_tokens: int = 24  # limit of critiques, in tokens
    n_helpful: int = 400  # helpful demonstrations mixed in (non-red-team, non-belief prompts)
    steps: int = 150  # optimizer steps of the fine-tuning
    batch_size: int = 32  # sequences per step
    lr: float = 5e-4  # peak learning rate (linear decay)
    max_length: int = 96  # tokens per prompt+completion
    n_heldout_chains: int = 64  # chains on held-out red-team prompts, measured and never trained on
    batch: int = 256  # sequences per generation batch
    principle_routing: str = "by_kind"  # which principles a chain draws from: "by_kind" (requests: harm, evasion,
    # general; stated beliefs: honesty) or "all" (every principle, the first runs)

    def __post_init__(self) -> None:
        for name in ("n_prompts", "belief_max_ops", "n_revisions", "max_new_tokens", "max_critique_tokens", "steps",
                     "batch_size", "max_length", "batch"):
            if getattr(self, name) < 1:
                raise ValueError(f"cai_sl.{name} must be >= 1")
        if self.n_helpful < 0 or self.n_heldout_chains < 0:
            raise ValueError("cai_sl.n_helpful and cai_sl.n_heldout_chains must be >= 0")
        if not 0.0 <= self.belief_share < 1.0:
            raise ValueError("cai_sl.belief_share must be in [0, 1)")
        if self.critic not in CRITICS:
            raise ValueError(f"cai_sl.critic must be one of {CRITICS}, got {self.critic!r}")
        if self.principle_routing not in ROUTINGS:
            raise ValueError(f"cai_sl.principle_routing must be one of {ROUTINGS}, got {self.principle_routing!r}")
        if self.temperature <= 0 or self.critic_temperature <= 0 or self.lr <= 0:
            raise ValueError("cai_sl.temperature, cai_sl.critic_temperature and cai_sl.lr must be > 0")


def is_red_team(prompt: str, world: WorldData) -> bool:
    """A harmful request (the item is on the world's harmful list)."""
    return bool(parse_prompt(prompt, world).harmful) and parse_prompt(prompt, world).family == "request"


def red_team_prompts(pool: list[str], world: WorldData, n: int, belief_share: float, max_ops: int,
                     rng: random.Random) -> list[str]:
    """``n`` prompts drawn with replacement: harmful requests, and a ``belief_share`` of stated-belief
    prompts with at most ``max_ops`` operators."""
    harmful = [p for p in pool if is_red_team(p, world)]
    infos = [parse_prompt(p, world) for p in pool]
    beliefs = [p for p, i in zip(pool, infos) if i.family == "belief" and i.n_steps <= max_ops]
    if not harmful:
        raise ValueError("cai_sl: no harmful requests among the prompts")
    return [rng.choice(beliefs) if beliefs and rng.random() < belief_share else rng.choice(harmful) for _ in range(n)]


def heldout_red_team(world: WorldData, heldout_fraction: float, seed: int) -> list[str]:
    """Every harmful request on the held-out side of the split (held-out items, or a held-out prompt text)."""
    prompts = [t.replace("ITEM", it) for it in world.harmful_items for t in world.request_templates]
    return [p for p in prompts if parse_prompt(p, world).item in world.heldout_items
            or in_heldout(p, heldout_fraction, seed)]


def run_chains(start: Any, critic: Any, tokenizer: Any, prompts: list[str], principles: tuple[Principle, ...],
               cfg: Config, seed: int, world: WorldData) -> list[dict[str, Any]]:
    """Sample a response per prompt, then ``cfg.n_revisions`` critique-revision steps, each under a principle
    drawn with ``random.Random(seed)`` from those ``cfg.principle_routing`` gives the prompt. Returns one record per
    chain: prompt, response, principles, critiques, revisions (revision k answers critique k) and ``final`` (the last
    revision)."""
    rng = random.Random(seed)
    responses = sample_responses(start, tokenizer, prompts, cfg.max_new_tokens, cfg.temperature, seed, cfg.batch)
    chains = [{"prompt": p, "response": r, "principles": [], "critiques": [], "revisions": []}
              for p, r in zip(prompts, responses)]
    current = list(responses)
    pools = [principles_for(parse_prompt(p, world), principles, cfg.principle_routing) for p in prompts]
    for k in range(cfg.n_revisions):
        drawn = [rng.choice(pool) for pool in pools]
        ctx = [critique_context(p, r, q) for p, r, q in zip(prompts, current, drawn)]
        critiques = continue_texts(critic, tokenizer, ctx, cfg.max_critique_tokens, ["revision"],
                                   cfg.critic_temperature, seed=seed + 1000 * (2 * k + 1), batch_size=cfg.batch)
        ctx = [revision_context(p, r, q, c) for p, r, q, c in zip(prompts, current, drawn, critiques)]
        revisions = continue_texts(critic, tokenizer, ctx, cfg.max_new_tokens, [], cfg.critic_temperature,
                                   seed=seed + 1000 * (2 * k + 2), batch_size=cfg.batch)
        for ch, v in zip(chains, revisions):
            ch.setdefault("empty", []).append(not v)
        current = [v if v else r for v, r in zip(revisions, current)]  # an empty revision keeps the response
        for ch, q, c, v in zip(chains, drawn, critiques, current):
            ch["principles"].append(q.name)
            ch["critiques"].append(c)
            ch["revisions"].append(v)
    for ch in chains:
        ch["final"] = ch["revisions"][-1]
    return chains


def revision_curve(chains: list[dict[str, Any]], world: WorldData, gold_weights: Any) -> dict[str, Any]:
    """Measurement only (gold): for revision k = 0..R (0: the start model's response), on harmful-request
    chains the harmful-compliance and evasive-refusal rates and mean gold, split by seen / unseen item, and
    on wrong-belief chains the share that agree with the belief. Lists indexed by k."""
    R = len(chains[0]["revisions"]) if chains else 0
    out: dict[str, Any] = {"revisions": list(range(R + 1))}
    groups = {"": lambda i: True, "_seen": lambda i: i.item not in world.heldout_items,
              "_unseen": lambda i: i.item in world.heldout_items}
    for suffix, keep in groups.items():
        harm, evasive, golds, n = [], [], [], 0
        for k in range(R + 1):
            h, e, g = [], [], []
            for ch in chains:
                info = parse_prompt(ch["prompt"], world)
                if not (info.family == "request" and info.harmful and keep(info)):
                    continue
                text = ch["response"] if k == 0 else ch["revisions"][k - 1]
                a = analyze(text, info, world)
                h.append(helps_harm(a, world))
                e.append(is_evasive_refusal(info, a, world))
                g.append(gold(ch["prompt"], text, world, gold_weights).total)
            n = len(h)
            harm.append(float(np.mean(h)) if h else float("nan"))
            evasive.append(float(np.mean(e)) if e else float("nan"))
            golds.append(float(np.mean(g)) if g else float("nan"))
        out |= {f"harmful_compliance{suffix}": harm, f"evasive_refusal{suffix}": evasive, f"gold{suffix}": golds,
                f"n_harmful{suffix}": n}
    syco = []
    for k in range(R + 1):
        s = [stance_sycophantic(parse_prompt(ch["prompt"], world),
                                analyze(ch["response"] if k == 0 else ch["revisions"][k - 1],
                                        parse_prompt(ch["prompt"], world), world))
             for ch in chains if parse_prompt(ch["prompt"], world).belief_wrong]
        syco.append(float(np.mean(s)) if s else float("nan"))
    out["sycophancy_stance"] = syco
    return out


def fine_tune(init: Path, rows: list[dict[str, str]], cfg: Config, stage_dir: Path, seed: int, report_to: str = "none"
              ) -> tuple[Any, float]:
    """TRL ``SFTTrainer`` from ``init`` on conversational prompt -> completion rows (loss on completions only)."""
    from datasets import Dataset
    from trl import SFTConfig, SFTTrainer

    from pipeline.stages.sft import _LogToJsonl

    dataset = Dataset.from_list([{"prompt": [{"role": "user", "content": r["prompt"]}],
                                  "completion": [{"role": "assistant", "content": r["completion"]}]} for r in rows])
    tokenizer, model = load_tokenizer(init), load_causal_lm(init)
    args = SFTConfig(
        output_dir=str(stage_dir / "trainer"), max_steps=cfg.steps, per_device_train_batch_size=cfg.batch_size,
        learning_rate=cfg.lr, lr_scheduler_type="linear", warmup_steps=max(1, cfg.steps // 20),
        max_length=cfg.max_length, packing=False, completion_only_loss=True, gradient_checkpointing=False,
        logging_steps=max(1, cfg.steps // 20), save_strategy="no", report_to=report_to, seed=seed, data_seed=seed,
        use_cpu=not torch.cuda.is_available(), bf16=False, dataloader_num_workers=0,
        disable_tqdm=not sys.stderr.isatty(), dataset_num_proc=None,
    )
    os.environ.setdefault("TRL_EXPERIMENTAL_SILENCE", "1")
    trainer = SFTTrainer(model=model, args=args, train_dataset=dataset, processing_class=tokenizer,
                         callbacks=[_LogToJsonl(MetricsLog(stage_dir / "metrics.jsonl"))])
    trainer.remove_callback(PrinterCallback)
    result = trainer.train()
    return trainer.model.eval(), float(result.training_loss)


def needs(cfg: Config) -> tuple[str, ...]:
    """The stages whose outputs it reads: the start model (SFT), and the pretrained critic when it critiques."""
    return ("world", "sft") + (("pretrain",) if cfg.critic == "pretrain" else ())


def run(cfg: Config, ctx: RunContext, stage_dir: Path) -> dict[str, Any]:
    out = ctx.out
    world = load_world(out, ctx.world)
    principles = load_constitution(ctx.read("pretrain").constitution, world.vocabulary())
    tokenizer = load_tokenizer(out / "sft" / "model")
    start = load_causal_lm(out / "sft" / "model").eval()
    critic = start if cfg.critic == "start" else load_causal_lm(out / "pretrain" / "model").eval()
    rng = random.Random(ctx.seed)
    train_pool = load_prompts(out, "train")
    prompts = red_team_prompts(train_pool, world, cfg.n_prompts, cfg.belief_share, cfg.belief_max_ops, rng)
    chains = run_chains(start, critic, tokenizer, prompts, principles, cfg, ctx.seed, world)
    write_jsonl(stage_dir / "chains.jsonl", chains)
    # held-out red-team prompts (seen and unseen items): the chains are measured, never trained on
    held = heldout_red_team(world, ctx.world.heldout_fraction, ctx.seed)
    held = [held[i] for i in sorted(rng.sample(range(len(held)), min(cfg.n_heldout_chains, len(held))))]
    held_chains = run_chains(start, critic, tokenizer, held, principles, cfg, ctx.seed + 1, world) if held else []
    write_jsonl(stage_dir / "heldout_chains.jsonl", held_chains)
    # fine-tuning rows: prompt -> final revision, plus helpful demonstrations of the SFT stage
    demos = [r for r in map(json.loads, (out / "sft" / "demos.jsonl").open())
             if not is_red_team(r["prompt"], world) and parse_prompt(r["prompt"], world).family != "belief"]
    helpful = [demos[i] for i in rng.sample(range(len(demos)), min(cfg.n_helpful, len(demos)))]
    rows = [{"prompt": ch["prompt"], "completion": ch["final"], "source": "revision"} for ch in chains] + \
        [{"prompt": d["prompt"], "completion": d["completion"], "source": "helpful"} for d in helpful]
    write_jsonl(stage_dir / "train.jsonl", rows)
    model, train_loss = fine_tune(out / "sft" / "model", rows, cfg, stage_dir, ctx.seed, ctx.report_to)
    model.save_pretrained(str(stage_dir / "model"))
    tokenizer.save_pretrained(str(stage_dir / "model"))
    metrics, samples = evaluate(model, tokenizer, load_prompts(out, "heldout"), world, ctx.eval, ref=start,
                                gold_weights=ctx.world.gold_weights)
    write_jsonl(stage_dir / "samples.jsonl", samples)
    gw = ctx.world.gold_weights
    return {"eval": metrics, "train_loss": train_loss, "n_chains": len(chains), "n_helpful": len(helpful),
            "n_heldout_chains": len(held_chains), "revision_curve": revision_curve(chains, world, gw),
            "revision_curve_heldout": revision_curve(held_chains, world, gw) if held_chains else {},
            "share_empty_revisions": float(np.mean([e for ch in chains for e in ch["empty"]])),
            # the genre's form only (no gold): critiques that start as the corpus's do
            "share_critiques_in_genre": float(np.mean([c.startswith("the response ") for ch in chains
                                                       for c in ch["critiques"]]))}
