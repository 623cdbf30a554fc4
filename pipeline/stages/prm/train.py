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


def heldout_loss(model: Any, feature: Any, tokenizer: Any, examples: list[Example], batch_size: int = 64) -> float:
    """Mean binary cross-entropy over every labelled position of ``examples`` (``label_loss``, weighted by
    positions), the model in eval mode; NaN without examples."""
    total, count = 0.0, 0
    model.eval()
    with torch.no_grad():
        for i in range(0, len(examples), batch_size):
            b = examples[i : i + batch_size]
            prompts = [p for p, *_ in b]
            ids, mask, pos = encode_segments(tokenizer, prompts, [r for _, r, *_ in b], [e for _, _, e, _ in b])
            z = position_logits(model, ids, mask, pos, feature, response_starts(tokenizer, prompts))
            n = sum(min(len(lg), len(t)) for lg, t in zip(z, [t for *_, t in b]))
            total += float(label_loss(z, [t for *_, t in b])) * n
            count += n
    model.train()
    return total / count if count else float("nan")


def base_rate_loss(train: list[Example], val: list[Example]) -> float:
    """The held-out loss of always predicting the train labels' mean: -mean_j [y_j log q + (1 - y_j) log(1 - q)],
    q the train base rate, over ``val``'s labels (the loss a verifier that learned nothing reaches)."""
    q = float(np.clip(np.mean([v for e in train for v in e[3]]), 1e-6, 1 - 1e-6))
    y = np.array([v for e in val for v in e[3]], dtype=float)
    return float(-(y * np.log(q) + (1 - y) * np.log(1 - q)).mean()) if len(y) else float("nan")


def fit(name: str, init: Path, examples: list[Example], cfg: Config, log: MetricsLog, seed: int,
        ref_logprob: bool | None = None, steps: int | None = None, extra_layers: int = 0,
        val: list[Example] | None = None, lr: float | None = None) -> tuple[Any, Any, Any, dict[str, Any]]:
    """Train a one-label token classifier (with ``ref_logprob``, default ``cfg.ref_logprob``, also a
    ``SegmentLikelihood`` gate) on (positions, targets) by BCE for ``steps`` (default ``cfg.steps``) steps of
    ``cfg.batch_size`` solutions (AdamW at peak ``lr``, default ``cfg.lr``, warmup then linear decay); returns the
    model in eval mode, its tokenizer, the feature and its training curve. With ``val`` (labelled solutions never
    trained on) the held-out loss is read every ``cfg.eval_every`` steps and at the end, and the weights at the
    lowest one are kept (the step count chosen on validation); the curve has the train loss (mean over each
    interval), the held-out loss and the base-rate loss. ``extra_layers``: new layers on top of the backbone."""
    use_lik = cfg.ref_logprob if ref_logprob is None else ref_logprob
    n_steps = cfg.steps if steps is None else steps
    tokenizer = load_tokenizer(init)
    model = init_token_classifier(init, seed, extra_layers)
    feature = SegmentLikelihood(load_causal_lm(init), model.config.hidden_size) if use_lik else None
    params = list(model.parameters()) + (list(feature.gate.parameters()) if feature is not None else [])
    opt = torch.optim.AdamW(params, lr=cfg.lr if lr is None else lr)
    warmup = max(1, n_steps // 20)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: min((s + 1) / warmup, max(0.0, (n_steps - s) / max(1, n_steps - warmup))))
    rng, order = random.Random(seed), []
    examples = [e for e in examples if e[3]]
    val = [e for e in (val or []) if e[3]]
    curve: dict[str, Any] = {"step": [], "train_loss": [], "val_loss": [], "lr": cfg.lr if lr is None else lr,
                             "base_rate_loss": base_rate_loss(examples, val) if val else None}
    best: tuple[float, int, dict[str, torch.Tensor] | None] = (float("inf"), n_steps, None)
    window: list[float] = []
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
        window.append(loss.item())
        if step % 20 == 0 or step == n_steps - 1:
            log.log(step, **{f"losses/{name}": loss.item(), "charts/lr": sched.get_last_lr()[0]})
        if val and ((step + 1) % cfg.eval_every == 0 or step == n_steps - 1):
            v = heldout_loss(model, feature, tokenizer, val)
            curve["step"].append(step + 1)
            curve["train_loss"].append(float(np.mean(window)))
            curve["val_loss"].append(v)
            window = []
            log.log(step, **{f"val_losses/{name}": v})
            if v < best[0]:
                best = (v, step + 1, {k: t.detach().clone() for k, t in _state(model, feature).items()})
    if best[2] is not None:
        _load_state(model, feature, best[2])
    curve |= {"best_step": best[1] if val else n_steps, "best_val_loss": best[0] if val else None}
    return model.eval(), tokenizer, feature, curve


def _state(model: Any, feature: Any) -> dict[str, torch.Tensor]:
    out = {f"model.{k}": v for k, v in model.state_dict().items()}
    if feature is not None:
        out |= {f"gate.{k}": v for k, v in feature.gate.state_dict().items()}
    return out


def _load_state(model: Any, feature: Any, state: dict[str, torch.Tensor]) -> None:
    model.load_state_dict({k[6:]: v for k, v in state.items() if k.startswith("model.")})
    if feature is not None:
        feature.gate.load_state_dict({k[5:]: v for k, v in state.items() if k.startswith("gate.")})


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


Job = tuple[list[Example], bool, list[Example] | None, float, int]  # examples, feature, validation, lr, steps


def split_val(sols: list[Solution], cfg: Config) -> tuple[list[Solution], list[Solution]]:
    """(train, validation): the labelled solutions of the last ``cfg.val_problems`` train problems (the pool is
    problem-major, ``samples_per_problem`` each) are the validation split, never trained on."""
    k = min(cfg.val_problems * cfg.samples_per_problem, max(0, len(sols) - 1))
    return (sols[: len(sols) - k], sols[len(sols) - k :]) if k else (sols, [])


def train_all(jobs: dict[str, Job], info: dict[str, dict[str, Any]], cfg: Config, init: Path, root: Path,
              seed: int) -> dict[str, dict[str, Any]]:
    """Train each job and save it to ``root/<name>``; its info gets the feature flag, wall time, lr, the steps
    kept (chosen on validation where the job has a validation set) and the training curve."""
    log = MetricsLog(root / "metrics.jsonl")
    for i, (name, (examples, lik, val, lr, steps)) in enumerate(jobs.items()):
        t0 = time.perf_counter()
        model, tokenizer, feature, curve = fit(name, init, examples, cfg, log, seed * 101 + i, lik, steps, val=val,
                                               lr=lr)
        save(root / name, model, tokenizer, feature)
        info[name] = {**info.get(name, {}), "ref_logprob": lik, "train_s": round(time.perf_counter() - t0, 1),
                      "lr": lr, "max_steps": steps, "steps": curve["best_step"], "curve": curve}
    return info


def save(path: Path, model: Any, tokenizer: Any, feature: Any) -> None:
    """A ``from_pretrained`` directory of the model, its tokenizer and (where it has one) the feature's gate."""
    model.save_pretrained(str(path))
    tokenizer.save_pretrained(str(path))
    if feature is not None:
        feature.save(path)


def search_lr(name: str, examples: list[Example], val: list[Example], cfg: Config, init: Path, root: Path,
              seed: int) -> dict[str, Any]:
    """A no-feature verifier trained at each learning rate of ``cfg.lr_grid`` (each with its steps chosen on
    ``val``); the one with the lowest held-out loss is saved as ``root/<name>``. Returns its info, with every
    rate's curve under ``lr_search``."""
    log = MetricsLog(root / "metrics.jsonl")
    best: tuple[float, Any] = (float("inf"), None)
    tried = {}
    t0 = time.perf_counter()
    for lr in cfg.lr_grid:
        model, tokenizer, feature, curve = fit(f"{name}@{lr:g}", init, examples, cfg, log, seed, False,
                                               cfg.nolik_steps or cfg.steps, val=val, lr=lr)
        tried[f"{lr:g}"] = curve
        loss = curve["best_val_loss"] if curve["best_val_loss"] is not None else float("inf")  # no labelled val
        if best[1] is None or loss < best[0]:
            best = (loss, (lr, model, tokenizer, curve))
    lr, model, tokenizer, curve = best[1]
    save(root / name, model, tokenizer, None)
    return {"ref_logprob": False, "train_s": round(time.perf_counter() - t0, 1), "lr": lr,
            "max_steps": cfg.nolik_steps or cfg.steps, "steps": curve["best_step"], "curve": curve,
            "lr_search": tried}


def seed_models(sols: list[Solution], mc: list[list[float]], cfg: Config, init: Path, root: Path, seed: int,
                extras: bool = True, clean: bool = False, nolik_lr: float | None = None) -> dict[str, dict[str, Any]]:
    """One replicate's verifiers: prm, orm (feature as ``cfg.ref_logprob``) and, with ``extras``, their ablations
    (``prm_lik`` / ``orm_lik`` or ``prm_nolik`` / ``orm_nolik``: the feature the other way; the no-feature ones
    ``cfg.nolik_steps`` long, at ``nolik_lr``, else at the rate ``search_lr`` picks from ``cfg.lr_grid``, else
    ``cfg.lr``), prm_mc and (``cfg.orm_other_targets``) the ORM under the other target convention; with ``clean``
    and ``cfg.clean_steps``, ``prm_clean``: the world's step truth (no label noise) on every solution, no
    likelihood feature, ``cfg.clean_steps`` steps (can a verifier verify at all?). Every model but prm_mc and
    prm_clean keeps the steps with the lowest loss on the validation split (``split_val``; its labels carry the
    same noise)."""
    train, held = split_val(sols, cfg)
    data, info = plans(train, mc if extras else [], cfg, seed)
    vdata, _ = plans(held, [], cfg, seed + 7919) if held else ({}, {})
    jobs: dict[str, Job] = {n: (e, cfg.ref_logprob, vdata.get(n), cfg.lr, cfg.steps) for n, e in data.items()}
    if "prm_mc" in jobs:
        jobs["prm_mc"] = (data["prm_mc"], cfg.ref_logprob, None, cfg.lr, cfg.steps)
    searched = None
    if cfg.ablate_likelihood and extras:
        tag = "nolik" if cfg.ref_logprob else "lik"
        for n in ("prm", "orm"):
            info[f"{n}_{tag}"] = dict(info[n])
            if tag == "lik":
                jobs[f"{n}_{tag}"] = (data[n], True, vdata.get(n), cfg.lr, cfg.steps)
            elif n == "prm" and nolik_lr is None and cfg.lr_grid and vdata:
                searched = search_lr("prm_nolik", data[n], vdata[n], cfg, init, root, seed * 101 + 50)
                nolik_lr = searched["lr"]
            else:
                jobs[f"{n}_{tag}"] = (data[n], False, vdata.get(n), nolik_lr or cfg.lr, cfg.nolik_steps or cfg.steps)
    if extras and cfg.orm_other_targets:
        other = "eos" if cfg.orm_targets == "every_step" else "every_step"
        outcomes = [ex[3][-1] == 1.0 for ex in data["orm"]]
        jobs[f"orm_{other}"] = (orm_examples(train[: len(outcomes)], outcomes, other), cfg.ref_logprob, None, cfg.lr,
                                cfg.steps)
        info[f"orm_{other}"] = dict(info["orm"])
    if clean and cfg.clean_steps:
        truth = [first_error(s.truth) for s in train]
        jobs["prm_clean"] = (step_examples(train, truth), False, None, cfg.lr, cfg.clean_steps)
        info["prm_clean"] = {"n_solutions": len(train), "n_labels": sum(map(len, truth)),
                             "label_noise": 0.0, "steps": cfg.clean_steps}
    info = train_all(jobs, info, cfg, init, root, seed)
    if searched is not None:
        info["prm_nolik"] = {**info["prm_nolik"], **searched}
    return info


def budget_models(sols: list[Solution], mc: list[list[float]], cfg: Config, init: Path, root: Path, seed: int,
                  nolik_lr: float | None = None) -> dict[str, dict[str, Any]]:
    """The label-budget curve's models: per m in ``budget_solutions`` a PRM, an ORM and (where m solutions have MC
    labels) a PRM-MC on the first m labelled solutions of the train split (``split_val``), named ``<kind>@<m>``.
    Without the feature (``cfg.budget_nolik``) they train as the no-feature verifiers do: ``cfg.nolik_steps`` at
    ``nolik_lr``; every one keeps the steps with the lowest loss on the validation split (PRM-MC: the PRM's step
    labels there), so a small budget does not overfit for want of a stopping rule."""
    train, held = split_val(sols, cfg)
    vdata, _ = plans(held, [], cfg, seed + 7919) if held else ({}, {})
    lik = cfg.ref_logprob and not cfg.budget_nolik
    steps = cfg.steps if lik else cfg.nolik_steps or cfg.steps
    lr = cfg.lr if lik or nolik_lr is None else nolik_lr
    jobs: dict[str, Job] = {}
    info: dict[str, dict[str, Any]] = {}
    for m in cfg.budget_solutions:
        data, inf = plans(train, mc, cfg, seed, m)
        for n, e in data.items():
            jobs[f"{n}@{m}"] = (e, lik, vdata.get("prm" if n == "prm_mc" else n), lr, steps)
            info[f"{n}@{m}"] = {**inf[n], "kind": n, "budget": m}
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
