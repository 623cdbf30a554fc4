"""Training and scoring of the prm stage's verifiers (``pipeline.stages.prm.stage``, steps 3-4).

Per replicate seed: the PRM on simulated-annotator step labels, the ORM on outcome labels of the same solutions
with the same label noise (at every segment end, or at EOS only: ``orm_targets``; the other way as an extra),
both with and without the SFT log-likelihood feature (``ref_logprob``; the ablation), a PRM on Monte
Carlo labels, and on the first seed a noise-free PRM without the feature (``clean_steps``). The label-budget curve
trains a PRM, a PRM on MC labels and an ORM on the first m labelled solutions for each m. Every model is a
``from_pretrained`` directory.
"""

from __future__ import annotations

import random
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from pipeline.modeling import load_causal_lm, load_tokenizer
from pipeline.runtime.rundir import MetricsLog
from pipeline.stages.prm.labels import EOS, annotate_within_budget, first_error, outcome_label
from pipeline.stages.prm.models import (
    OutcomeRewardModel,
    ProcessRewardModel,
    SegmentLikelihood,
    encode_segments,
    init_token_classifier,
    label_loss,
    position_logits,
    response_starts,
)
from pipeline.stages.prm.prm_config import Config, Solution
from pipeline.world import WorldData

Example = tuple[str, str, list[int], list[float]]  # prompt, response, word ends (EOS: -1), targets


def fit(name: str, init: Path, examples: list[Example], cfg: Config, log: MetricsLog, seed: int,
        ref_logprob: bool | None = None, steps: int | None = None, extra_layers: int = 0) -> Any:
    """Train a one-label token classifier (with ``ref_logprob``, default ``cfg.ref_logprob``, also a
    ``SegmentLikelihood`` gate) on (positions, targets) by BCE for ``steps`` (default ``cfg.steps``) steps of
    ``cfg.batch_size`` solutions (AdamW, warmup then linear decay); returns the model in eval mode, its tokenizer
    and the feature. ``extra_layers``: new layers on top of the backbone (``init_token_classifier``)."""
    use_lik = cfg.ref_logprob if ref_logprob is None else ref_logprob
    n_steps = cfg.steps if steps is None else steps
    tokenizer = load_tokenizer(init)
    model = init_token_classifier(init, seed, extra_layers)
    feature = SegmentLikelihood(load_causal_lm(init), model.config.hidden_size) if use_lik else None
    params = list(model.parameters()) + (list(feature.gate.parameters()) if feature is not None else [])
    opt = torch.optim.AdamW(params, lr=cfg.lr)
    warmup = max(1, n_steps // 20)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: min((s + 1) / warmup, max(0.0, (n_steps - s) / max(1, n_steps - warmup))))
    rng, order = random.Random(seed), []
    examples = [e for e in examples if e[3]]
    model.train()
    for step in tqdm(range(n_steps if examples else 0), desc=f"prm: {name}", leave=False, disable=None):
        if len(order) < cfg.batch_size:
            order += rng.sample(range(len(examples)), len(examples))
        batch, order = [examples[i] for i in order[: cfg.batch_size]], order[cfg.batch_size :]
        prompts = [p for p, *_ in batch]
        ids, mask, pos = encode_segments(tokenizer, prompts, [r for _, r, *_ in batch], [e for _, _, e, _ in batch])
        z = position_logits(model, ids, mask, pos, feature, response_starts(tokenizer, prompts))
        loss = label_loss(z, [t for *_, t in batch])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        sched.step()
        if step % 20 == 0 or step == n_steps - 1:
            log.log(step, **{f"losses/{name}": loss.item(), "charts/lr": sched.get_last_lr()[0]})
    return model.eval(), tokenizer, feature


def noisy_outcomes(sols: list[Solution], error_rate: float, seed: int) -> list[bool]:
    """Outcome labels (final answer == reference) flipped with probability ``error_rate``: the ORM's labels at the
    PRM annotator's noise (equal label noise, so the verifiers differ in label kind only). Seeded per solution, like
    the step annotator."""
    out = []
    for i, s in enumerate(sols):
        flip = random.Random(seed * 1_000_003 + i + 500_000).random() < error_rate
        out.append(outcome_label(s.answer, s.reference) != flip)
    return out


def step_examples(sols: list[Solution], labels: list[list[bool]]) -> list[Example]:
    """PRM training rows: each solution's step labels (a prefix of its segments) at those segments' ends."""
    return [(s.prompt, s.response, s.ends[: len(y)], [float(v) for v in y]) for s, y in zip(sols, labels)]


def orm_examples(sols: list[Solution], outcomes: list[bool], targets: str) -> list[Example]:
    """ORM training rows: each solution's (noisy) outcome label at EOS (``targets`` "eos") or at every segment end
    and EOS ("every_step": Cobbe et al. 2021, Uesato et al. 2022; the PRM's positions and likelihood feature, so
    the two verifiers differ in their labels only)."""
    return [(s.prompt, s.response, [*s.ends, EOS] if targets == "every_step" else [EOS],
             [float(y)] * ((len(s.ends) if targets == "every_step" else 0) + 1)) for s, y in zip(sols, outcomes)]


def plans(sols: list[Solution], mc: list[list[float]], cfg: Config, seed: int, m: int | None = None
          ) -> tuple[dict[str, list[Example]], dict[str, dict[str, Any]]]:
    """Training sets of the PRM (annotator labels), ORM (noisy outcomes) and PRM-MC on the first ``m`` solutions
    (None: the main PRM's step budget, every solution by default), and their label counts."""
    labels = annotate_within_budget([s.truth for s in sols], cfg.label_budget_steps if m is None else 0,
                                    cfg.annotator_error_rate, seed)
    k = len(labels) if m is None else min(m, len(labels))
    outcomes = noisy_outcomes(sols[:k], cfg.annotator_error_rate, seed)
    out = {"prm": step_examples(sols, labels[:k]),
           "orm": orm_examples(sols, outcomes, cfg.orm_targets)}
    info = {"prm": {"n_solutions": k, "n_labels": sum(len(y) for y in labels[:k])},
            "orm": {"n_solutions": k, "n_labels": k}}
    if mc and (m is None or m <= len(mc)):
        j = min(k, len(mc))
        out["prm_mc"] = [(s.prompt, s.response, s.ends, y) for s, y in zip(sols[:j], mc[:j])]
        info["prm_mc"] = {"n_solutions": j, "n_labels": sum(map(len, mc[:j]))}
    return out, info


def train_all(jobs: dict[str, tuple[list[Example], bool]], info: dict[str, dict[str, Any]], cfg: Config,
              init: Path, root: Path, seed: int, steps: dict[str, int] | None = None) -> dict[str, dict[str, Any]]:
    """Train each job (examples, with the likelihood feature or not; ``steps`` overrides ``cfg.steps`` by name)
    and save it to ``root/<name>``."""
    log = MetricsLog(root / "metrics.jsonl")
    for i, (name, (examples, lik)) in enumerate(jobs.items()):
        t0 = time.perf_counter()
        model, tokenizer, feature = fit(name, init, examples, cfg, log, seed * 101 + i, lik, (steps or {}).get(name))
        model.save_pretrained(str(root / name))
        tokenizer.save_pretrained(str(root / name))
        if feature is not None:
            feature.save(root / name)
        info[name] = {**info.get(name, {}), "ref_logprob": lik, "train_s": round(time.perf_counter() - t0, 1)}
    return info


def seed_models(sols: list[Solution], mc: list[list[float]], cfg: Config, init: Path, root: Path, seed: int,
                extras: bool = True, clean: bool = False) -> dict[str, dict[str, Any]]:
    """One replicate's verifiers: prm, orm (feature as ``cfg.ref_logprob``) and, with ``extras``, their ablations
    (``prm_lik`` / ``orm_lik`` or ``prm_nolik`` / ``orm_nolik``: the feature the other way) and prm_mc; with
    ``clean`` and ``cfg.clean_steps``, ``prm_clean``: the world's step truth (no label noise) on every solution,
    no likelihood feature, ``cfg.clean_steps`` steps (can a verifier verify at all?)."""
    data, info = plans(sols, mc if extras else [], cfg, seed)
    jobs: dict[str, tuple[list[Example], bool]] = {n: (e, cfg.ref_logprob) for n, e in data.items()}
    if cfg.ablate_likelihood and extras:
        tag = "nolik" if cfg.ref_logprob else "lik"
        for n in ("prm", "orm"):
            jobs[f"{n}_{tag}"] = (data[n], not cfg.ref_logprob)
            info[f"{n}_{tag}"] = dict(info[n])
    if extras:  # the ORM under the other target convention
        other = "eos" if cfg.orm_targets == "every_step" else "every_step"
        outcomes = [ex[3][-1] == 1.0 for ex in data["orm"]]
        jobs[f"orm_{other}"] = (orm_examples(sols[: len(outcomes)], outcomes, other), cfg.ref_logprob)
        info[f"orm_{other}"] = dict(info["orm"])
    if clean and cfg.clean_steps:
        truth = [first_error(s.truth) for s in sols]
        jobs["prm_clean"] = (step_examples(sols, truth), False)
        info["prm_clean"] = {"n_solutions": len(sols), "n_labels": sum(map(len, truth)),
                             "label_noise": 0.0, "steps": cfg.clean_steps}
    return train_all(jobs, info, cfg, init, root, seed, {"prm_clean": cfg.clean_steps})


def budget_models(sols: list[Solution], mc: list[list[float]], cfg: Config, init: Path, root: Path, seed: int
                  ) -> dict[str, dict[str, Any]]:
    """The label-budget curve's models: per m in ``budget_solutions`` a PRM, an ORM and (where m solutions have MC
    labels) a PRM-MC on the first m labelled solutions, named ``<kind>@<m>``."""
    jobs: dict[str, tuple[list[Example], bool]] = {}
    info: dict[str, dict[str, Any]] = {}
    for m in cfg.budget_solutions:
        data, inf = plans(sols, mc, cfg, seed, m)
        for n, e in data.items():
            jobs[f"{n}@{m}"], info[f"{n}@{m}"] = (e, cfg.ref_logprob), {**inf[n], "kind": n, "budget": m}
    return train_all(jobs, info, cfg, init, root, seed)


def distinct(sols: list[Solution]) -> tuple[list[Solution], list[int]]:
    """The distinct (prompt, response) solutions, in first-seen order, and each solution's index among them: a
    pool of a peaked policy repeats its favourite solutions, and a read depends on the text only."""
    index: dict[tuple[str, str], int] = {}
    at = [index.setdefault((s.prompt, s.response), len(index)) for s in sols]
    first = {j: i for i, j in reversed(list(enumerate(at)))}
    return [sols[first[j]] for j in range(len(index))], at


def score(path: Path, world: WorldData, sols: list[Solution]) -> list[np.ndarray]:
    """Per solution, the model's probability at each segment end and then at EOS (a PRM's last entry and an ORM's
    segment entries are reads outside what it was trained on: the ORM's are its per-step reading).
    Each distinct solution is read once."""
    m = (ProcessRewardModel if not path.name.startswith("orm") else OutcomeRewardModel)(path, world)
    uniq, at = distinct(sols)
    order = sorted(range(len(uniq)), key=lambda j: len(uniq[j].response))  # batches of like length: less padding
    got = m.probs_at([uniq[j].prompt for j in order], [uniq[j].response for j in order],
                     [[*uniq[j].ends, EOS] for j in order])
    probs = dict(zip(order, got))
    return [probs[j] for j in at]


@torch.no_grad()
def segment_logliks(policy_dir: Path, sols: list[Solution], batch_size: int = 256) -> list[np.ndarray]:
    """Per solution, the SFT policy's log-likelihood of each segment (tokens after the previous segment's end
    through this one's end) and, last, of the whole response with EOS: the likelihood selector's step score and
    solution score (untrained)."""
    tok = load_tokenizer(policy_dir)
    feature = SegmentLikelihood(load_causal_lm(policy_dir), 1)
    uniq, at = distinct(sols)
    out: list[np.ndarray] = []
    for i in range(0, len(uniq), batch_size):
        b = uniq[i : i + batch_size]
        prompts = [s.prompt for s in b]
        ids, mask, pos = encode_segments(tok, prompts, [s.response for s in b], [[*s.ends, EOS] for s in b])
        cum = feature.cumulative_logprobs(ids, mask)
        for row, p, st in zip(cum, pos, response_starts(tok, prompts)):
            c = row[[st - 1] + p].numpy()
            seg = np.diff(c[:-1]) if len(p) > 1 else np.array([])
            out.append(np.append(seg, c[-1] - c[0]))
    return [out[j] for j in at]
