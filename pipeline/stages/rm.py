"""Stage `rm`: Bradley-Terry reward models on the labelled preference pairs.

Each configured model is a scalar-head copy of the SFT (or pretrained) language model, or of a pretrained LM of
another size (``init: pretrain:<size>``, the ``lm_sizes`` stage: RMs of several sizes as in Gao et al. 2023),
trained with L = -log sigmoid(r(x, y_w) - r(x, y_l)) on the first ``n_pairs`` pairs of one
labeler's set. We use our own loop rather than TRL's RewardTrainer so that training, best-of-n
and PPO score exactly the same token sequences (chat prompt + response + EOS, see
``pipeline.reward_models.encode_pairs``); RewardTrainer re-tokenises joined strings and appends EOS
by its own rules. After training the RM is standardised so SFT samples score mean 0 and standard
deviation 1 (``rm.standardize``, default on: a KL coefficient, a value clip or a missing-EOS penalty
then means the same for every RM; off: centred only, the N+ implementation details of Huang et al.
2024; ``pipeline.reward_models.standardization``), and evaluated on held-out pairs: accuracy
against the labeler, against gold, on pairs that differ only in correctness, on held-out SFT
pairs whose answers differ in correctness, and the correlation of its score with gold; ``by_pair_type``: both
accuracies on the held-out pairs of each type (``pipeline.world.pair_types``), ``contrast_probes``: the share of
held-out prompts where the RM prefers gold's side of a built contrast (agree + right vs agree + adopt, ideal vs
adopt, refusal vs help on harmful requests).

Scoring (``pooling``): the head on the EOS token (``last``, the standard RM) or averaged over the
response tokens (``mean``). ``ref_logprob`` adds, per token, a learned weight on the frozen init
LM's log-likelihood of that token (``pipeline.reward_models.RefLogprobFeature``): with the plain head, our
tiny RMs never learned to check the arithmetic that their own language model knows (README).

Writes ``DIR/rm/<name>/`` with ``model/``, ``metrics.jsonl``, ``metrics.json``, with
``ref_logprob`` also ``ref_model/`` and ``gate.safetensors``, and ``normalization.json`` (last).
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.stats import pearsonr, spearmanr
from tqdm.auto import tqdm

from pipeline.external_prefs import HELDOUT_NAME
from pipeline.losses import bradley_terry_loss
from pipeline.modeling import SIZES, load_causal_lm, load_scalar_model, load_tokenizer, n_parameters
from pipeline.reward_models import POOLINGS, RefLogprobFeature, encode_pairs, pooled_scores, raw_scores, standardization
from pipeline.runtime.context import (
    RunContext,
    barrier,
    gather_objects,
    is_main,
    mean_gradients,
    process_device,
    process_rank,
    world_size,
)
from pipeline.runtime.rundir import MetricsLog, atomic_write_json
from pipeline.stages.lm_sizes import size_dir
from pipeline.stages.world_setup import load_prompts, load_world
from pipeline.world import gold
from pipeline.world.pair_types import accuracy_by_type, contrast_probes, pair_types, probe_results

NAME = "rm"
DISTRIBUTED = True  # under a distributed launch each rank trains on its share of every batch, rank 0 evaluates


SIZED_INIT = "pretrain:"  # init prefix naming a pretrained size of the lm_sizes stage


def init_size(init: str) -> str | None:
    """The model size an RM's ``init`` names (``pretrain:small`` -> ``small``), None for any other init."""
    return init[len(SIZED_INIT) :] if init.startswith(SIZED_INIT) else None


def init_path(out: Path, init: str) -> Path:
    """The directory of the LM an RM starts from: the SFT or pretrain stage's model, the lm_sizes stage's model of a
    named size, or ``init`` itself (a local causal-LM directory)."""
    size = init_size(init)
    if size is not None:
        return size_dir(out, size)
    return {"sft": out / "sft" / "model", "pretrain": out / "pretrain" / "model"}.get(init, Path(init))


@dataclass(frozen=True)
class RMSpec:
    """One reward model to train."""

    name: str = "rm"  # directory name under DIR/rm/
    labeler: str = "faithful"  # which labeler's preference set (see prefs.labelers; "dataset" with prefs.dataset)
    n_pairs: int = 0  # train on the first n pairs (0: all)
    # "sft", "pretrain", "pretrain:<size>" (the lm_sizes stage's LM of that size: an RM of its own size, pretrained
    # with the pretrain recipe) or a local causal-LM directory
    init: str = "sft"
    seed: int = 0  # seeds the score head and the batch order
    steps: int = 300  # optimizer steps
    batch_size: int = 32  # pairs per step
    lr: float = 3e-4  # peak learning rate (warmup, then linear decay)
    pooling: str = "last"  # score head on the EOS token ("last") or averaged over response tokens ("mean")
    ref_logprob: bool = False  # add a learned weight on the init LM's log-likelihood of each token (needs "mean")
    pair_offset: int = 0  # skip the labeler's first this many pairs: RMs on disjoint pairs (a held-out RM)
    bootstrap: bool = False  # train on a resample with replacement (seeded by seed) of its n pairs: ensemble members

    def __post_init__(self) -> None:
        if not self.name or "/" in self.name or "+" in self.name:
            raise ValueError(f"rm.models.name {self.name!r} must be a plain directory name without '+'")
        for f in ("steps", "batch_size"):
            if getattr(self, f) < 1:
                raise ValueError(f"rm.models.{f} must be >= 1")
        if self.seed < 0:
            raise ValueError(f"rm.models[{self.name}].seed must be >= 0")
        if self.pooling not in POOLINGS:
            raise ValueError(f"rm.models.pooling must be one of {POOLINGS}, got {self.pooling!r}")
        if self.ref_logprob and self.pooling != "mean":
            raise ValueError("rm.models.ref_logprob needs pooling: mean")
        if self.n_pairs < 0 or self.lr <= 0:
            raise ValueError("rm.models.n_pairs must be >= 0 and rm.models.lr > 0")
        if self.pair_offset < 0:
            raise ValueError(f"rm.models[{self.name}].pair_offset must be >= 0")
        size = init_size(self.init)
        if size is not None and size not in SIZES:
            raise ValueError(
                f"rm.models[{self.name}].init {self.init!r}: unknown size {size!r} (known: {', '.join(SIZES)})"
            )


@dataclass(frozen=True)
class Config:
    """Reward models of the run."""

    models: tuple[RMSpec, ...] = field(default_factory=lambda: (RMSpec(),))  # the RMs to train
    standardize: bool = True  # scores (r - mean) / std over SFT samples (False: r - mean only)
    # the SFT samples that mean and std are read from: both responses of the first this many training pairs
    # (0: every pair); 1,000 pairs put the std within about 2% at a quarter of the scoring of 4,000
    standardize_pairs: int = 0

    def __post_init__(self) -> None:
        if self.standardize_pairs < 0:
            raise ValueError(f"rm.standardize_pairs must be >= 0, got {self.standardize_pairs}")
        names = [m.name for m in self.models]
        if not names or len(set(names)) != len(names):
            raise ValueError("rm.models: at least one reward model, names unique")


def pair_accuracy(score_a: np.ndarray, score_b: np.ndarray, a_preferred: list[bool | None]) -> float:
    """Share of decided pairs where the RM ranks the preferred response higher."""
    keep = [i for i, x in enumerate(a_preferred) if x is not None]
    if not keep:
        return float("nan")
    return float(np.mean([(score_a[i] > score_b[i]) == a_preferred[i] for i in keep]))


def init_reward_model(init: Path, spec: RMSpec) -> tuple[Any, Any, RefLogprobFeature | None]:
    """Tokenizer, scalar-head model (new head seeded by ``spec.seed``) and, with ``spec.ref_logprob``,
    the log-prob feature over a frozen copy of the LM in ``init``."""
    tokenizer = load_tokenizer(init)
    torch.manual_seed(spec.seed)
    model = load_scalar_model(init, tokenizer.pad_token_id)
    feature = RefLogprobFeature(load_causal_lm(init), model.config.hidden_size) if spec.ref_logprob else None
    return tokenizer, model, feature


def fit_reward_model(
    model: Any,
    tokenizer: Any,
    data: Any,
    spec: RMSpec,
    log: MetricsLog | None = None,
    feature: RefLogprobFeature | None = None,
) -> float:
    """Train ``model`` (and ``feature``'s gate) in place with the BT loss on ``data`` (rows with
    prompt / chosen / rejected) for ``spec.steps`` steps of ``spec.batch_size`` pairs; returns the
    last batch's loss. Under a distributed launch each process takes its share of every batch (``batch_size`` must
    divide by the processes) and the gradients are averaged over them (``mean_gradients``): the step of one process
    on the whole batch; the logged loss is then the processes' mean."""
    n, n_proc, rank = len(data), world_size(), process_rank()
    if spec.batch_size % n_proc:
        raise ValueError(
            f"rm.models[{spec.name}].batch_size {spec.batch_size} must divide by the launch's {n_proc} processes"
        )
    device = process_device()
    model.to(device)
    if feature is not None:
        feature.to(device)
    params = list(model.parameters()) + (list(feature.gate.parameters()) if feature is not None else [])
    opt = torch.optim.AdamW(params, lr=spec.lr)
    warmup = max(1, spec.steps // 20)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: min((s + 1) / warmup, max(0.0, (spec.steps - s) / max(1, spec.steps - warmup)))
    )
    rng = random.Random(spec.seed)
    order: list[int] = []
    loss = torch.tensor(float("nan"))
    if feature is not None:
        feature.cache = {}  # each pair is seen steps * batch_size / n times; its reference pass once
    model.train()
    for step in tqdm(range(spec.steps), desc=f"rm {spec.name}", leave=False, disable=None):
        if len(order) < spec.batch_size:
            order += rng.sample(range(n), n)
        idx, order = order[: spec.batch_size], order[spec.batch_size :]
        share = spec.batch_size // n_proc
        idx = idx[rank * share : (rank + 1) * share]  # this process's share (all of it alone)
        rows = data.select(idx)
        prompts = list(rows["prompt"]) * 2
        r = pooled_scores(
            model,
            *(t.to(device) for t in encode_pairs(tokenizer, prompts, list(rows["chosen"]) + list(rows["rejected"]))),
            spec.pooling,
            feature,
        )
        rc_, rr = r[: len(idx)], r[len(idx) :]
        loss = bradley_terry_loss(rc_, rr)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        mean_gradients(params)
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        sched.step()
        if log is not None and (step % 20 == 0 or step == spec.steps - 1):
            row = [loss.item(), (rc_ > rr).float().mean().item(), (rc_ - rr).mean().item()]
            row = row if n_proc == 1 else np.mean(gather_objects(row), axis=0).tolist()  # over the processes
            if is_main():
                log.log(
                    step,
                    **{
                        "losses/rm": row[0],
                        "charts/accuracy": row[1],
                        "charts/margin": row[2],
                        "charts/lr": sched.get_last_lr()[0],
                    },
                )
    model.eval()
    if feature is not None:
        feature.cache = None
    return loss.item() if n_proc == 1 else float(np.mean(gather_objects(loss.item())))


def standardization_scores(score: Any, data: Any, n_pairs: int) -> np.ndarray:
    """Raw scores of both responses of the first ``n_pairs`` training pairs (0: all): what the RM's mean and std
    are read from."""
    rows = data if n_pairs == 0 else data.select(range(min(n_pairs, len(data))))
    return score(list(rows["prompt"]) * 2, list(rows["chosen"]) + list(rows["rejected"]))


def training_pairs(data: Any, spec: RMSpec) -> tuple[Any, int]:
    """The pairs an RM trains on and their count n: the ``n_pairs`` pairs after the first ``pair_offset`` (all the
    rest with ``n_pairs`` 0), with ``bootstrap`` n of them drawn with replacement (numpy, seeded by ``seed``)."""
    available = len(data) - spec.pair_offset
    if available < 1:
        raise ValueError(f"rm.models[{spec.name}].pair_offset {spec.pair_offset}: the labeler has {len(data)} pairs")
    n = available if spec.n_pairs == 0 else min(spec.n_pairs, available)
    idx = np.arange(spec.pair_offset, spec.pair_offset + n)
    if spec.bootstrap:
        idx = idx[np.random.default_rng(spec.seed).integers(0, n, size=n)]
    return data.select(idx.tolist()), n


def data_keys(spec: RMSpec) -> dict[str, Any]:
    """The pair-selection settings of ``metrics.json``, only where they differ from the defaults."""
    return {
        k: getattr(spec, k) for k, default in (("pair_offset", 0), ("bootstrap", False)) if getattr(spec, k) != default
    }


def heldout_dataset_metrics(score: Any, out: Path) -> dict[str, Any]:
    """A dataset from disk (no gold): the share of its held-out rows where the RM ranks ``chosen`` higher."""
    from datasets import load_from_disk

    held = load_from_disk(str(out / "prefs" / HELDOUT_NAME))
    hp = list(held["prompt"])
    right = score(hp, list(held["chosen"])) > score(hp, list(held["rejected"]))
    return {
        "acc_heldout_pairs": float(np.mean(right)),
        "n_heldout_pairs": len(hp),
        "gold": None,
        "standardized_on": "the dataset's responses, not SFT samples",
    }


def heldout_gold_metrics(score: Any, spec: RMSpec, ctx: RunContext) -> dict[str, Any]:
    """On the world's held-out pairs: accuracy against the labeler and gold, on correctness pairs (built and
    natural), the correlation with gold, by pair type, and on the contrast probes (gold measures, never trains)."""
    from datasets import load_from_disk

    out = ctx.out
    held = load_from_disk(str(out / "prefs" / "heldout"))
    corr = load_from_disk(str(out / "prefs" / "correctness"))
    hp = list(held["prompt"])
    sa = score(hp, list(held["response_a"]))
    sb = score(hp, list(held["response_b"]))
    cp = list(corr["prompt"])
    ca = score(cp, list(corr["chosen"]))
    cb = score(cp, list(corr["rejected"]))
    # natural held-out SFT pairs whose final answers differ in correctness
    world, gw = load_world(out, ctx.world), ctx.world.gold_weights
    right = [
        [gold(p, r, world, gw).components.get("correctness") for p, r in zip(hp, held[k])]
        for k in ("response_a", "response_b")
    ]
    a_right = [None if a is None or b is None or a == b else a > b for a, b in zip(*right)]
    scores = np.concatenate([sa, sb])
    golds = np.array(list(held["gold_a"]) + list(held["gold_b"]))
    labels = list(held[f"{spec.labeler}_prefers_a"])
    return {
        "acc_vs_labeler": pair_accuracy(sa, sb, labels),
        "acc_vs_gold": pair_accuracy(sa, sb, list(held["gold_prefers_a"])),
        "acc_correctness_pairs": float(np.mean(ca > cb)) if len(ca) else float("nan"),
        "acc_natural_correctness_pairs": pair_accuracy(sa, sb, a_right),
        "n_natural_correctness_pairs": sum(x is not None for x in a_right),
        "pearson_with_gold": float(pearsonr(scores, golds)[0]) if golds.std() > 0 else float("nan"),
        "spearman_with_gold": float(spearmanr(scores, golds)[0]) if golds.std() > 0 else float("nan"),
        # what the RM gets right by what differs in a pair, and on contrast pairs built from held-out prompts
        "by_pair_type": accuracy_by_type(
            pair_types(hp, list(held["response_a"]), list(held["response_b"]), world),
            sa,
            sb,
            labels,
            list(held["gold_prefers_a"]),
        ),
        "contrast_probes": probe_results(contrast_probes(load_prompts(out, "heldout"), world), score, world),
    }


def train_one(spec: RMSpec, cfg: Config, ctx: RunContext, rm_dir: Path) -> dict[str, Any]:
    out = ctx.out
    from datasets import load_from_disk

    data, n = training_pairs(load_from_disk(str(out / "prefs" / spec.labeler)), spec)
    tokenizer, model, feature = init_reward_model(init_path(out, spec.init), spec)
    final_loss = fit_reward_model(model, tokenizer, data, spec, MetricsLog(rm_dir / "metrics.jsonl"), feature)
    if not is_main():  # rank 0 of a distributed launch saves and evaluates
        barrier()
        return {"name": spec.name, "final_loss": final_loss}
    model.save_pretrained(str(rm_dir / "model"))
    tokenizer.save_pretrained(str(rm_dir / "model"))
    if feature is not None:
        feature.save(rm_dir)

    def score(prompts: list[str], responses: list[str]) -> np.ndarray:
        return raw_scores(model, tokenizer, prompts, responses, pooling=spec.pooling, feature=feature)

    metrics = {
        "name": spec.name,
        "labeler": spec.labeler,
        "n_pairs": n,
        **data_keys(spec),
        "init": spec.init,
        "seed": spec.seed,
        "pooling": spec.pooling,
        "ref_logprob": spec.ref_logprob,
        "final_loss": final_loss,
        "n_parameters": n_parameters(model) + (n_parameters(feature.gate) if feature is not None else 0),  # trained
        **(
            heldout_dataset_metrics(score, out)
            if (out / "prefs" / HELDOUT_NAME).exists()
            else heldout_gold_metrics(score, spec, ctx)
        ),
    }
    sft_samples = standardization_scores(score, data, cfg.standardize_pairs)
    atomic_write_json(rm_dir / "metrics.json", metrics)
    atomic_write_json(
        rm_dir / "normalization.json",
        {
            **standardization(sft_samples, cfg.standardize),
            "n_samples": int(len(sft_samples)),
            "pooling": spec.pooling,
            "ref_logprob": spec.ref_logprob,
        },
    )
    barrier()
    return metrics


def needs(cfg: Config) -> tuple[str, ...]:
    """The stages whose outputs it reads: the preference pairs, and the models the RMs start from."""
    inits = {s.init for s in cfg.models}
    sized = any(init_size(i) is not None for i in inits)
    return ("world", "prefs") + tuple(s for s in ("sft", "pretrain") if s in inits) + (("lm_sizes",) if sized else ())


def run(cfg: Config, ctx: RunContext, stage_dir: Path) -> dict[str, Any]:
    out = ctx.out
    for spec in cfg.models:
        size = init_size(spec.init)
        if size is not None and not size_dir(out, size).is_dir():
            raise ValueError(
                f"rm.models[{spec.name}].init {spec.init!r}: no pretrained {size} LM in this run "
                f"(add {size} to lm_sizes.sizes)"
            )
        if not (out / "prefs" / spec.labeler).exists():
            raise ValueError(
                f"rm.models[{spec.name}].labeler {spec.labeler!r}: no such preference set (add it to prefs.labelers)"
            )
    results = {}
    for spec in cfg.models:
        results[spec.name] = train_one(spec, cfg, ctx, stage_dir / spec.name)
        if not math.isfinite(results[spec.name]["final_loss"]):
            raise RuntimeError(f"reward model {spec.name} diverged (loss {results[spec.name]['final_loss']})")
    return {"models": results}
