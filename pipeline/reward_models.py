"""Reward sources as plain callables ``(prompts, responses) -> scores``.

A program (gold, see ``pipeline.world.GoldReward``), a trained reward model and an
ensemble of reward models all fit the same slot.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import load_file, save_file
from transformers import PreTrainedModel, PreTrainedTokenizerFast

from pipeline.modeling import chat_prompt, load_causal_lm, load_scalar_model, load_tokenizer
from pipeline.reward_spec import RewardSpec, combine_scores
from pipeline.sampling import fast_path_supported, llama_hidden, lm_logits, sequence_logprobs

POOLINGS = ("last", "mean")


def encode_pairs(tokenizer: PreTrainedTokenizerFast, prompts: list[str], responses: list[str],
                 max_length: int = 128) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Chat prompt + response + EOS, right-padded, shapes (B, T): exactly what a reward model
    is trained on and what it scores later (no re-tokenisation mismatch). Returns input ids,
    attention mask and response mask (1 on the response tokens and the EOS)."""
    distinct = list(dict.fromkeys(prompts))
    texts = [chat_prompt(tokenizer, p) for p in distinct]
    heads = {p: (t, len(x)) for p, t, x in  # per distinct prompt: chat text, its token count
             zip(distinct, texts, tokenizer(texts, add_special_tokens=False)["input_ids"])}
    ids, starts = [], []
    for (_, n_head), x in zip((heads[p] for p in prompts),
                              tokenizer([heads[p][0] + " " + r for p, r in zip(prompts, responses)],
                                        add_special_tokens=False)["input_ids"]):
        ids.append(x[: max_length - 1] + [tokenizer.eos_token_id])
        starts.append(min(n_head, len(ids[-1]) - 1))
    width = max(len(x) for x in ids)
    pad = tokenizer.pad_token_id
    input_ids = torch.tensor([x + [pad] * (width - len(x)) for x in ids])
    mask = torch.tensor([[1] * len(x) + [0] * (width - len(x)) for x in ids])
    response = torch.tensor([[0] * s + [1] * (len(x) - s) + [0] * (width - len(x)) for x, s in zip(ids, starts)])
    return input_ids, mask, response


def cached_rows(cache: dict[tuple[Any, bytes], torch.Tensor], tag: Any, input_ids: torch.Tensor,
                attention_mask: torch.Tensor, compute: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
                max_rows: int = 0) -> list[torch.Tensor] | None:
    """Per row of a right-padded batch, ``compute(ids, mask)[row, :length]`` (on the CPU), computed once per
    distinct row: rows found in ``cache`` under (``tag``, the row's tokens) are read from it, the others go through
    one call of ``compute`` on just them, cut to their width (a row's values must depend on its own tokens only).
    ``max_rows`` > 0: a cache that would grow past it is emptied first. None when the batch is not right-padded."""
    n = attention_mask.sum(1, keepdim=True)
    if not torch.equal(attention_mask.bool(), torch.arange(input_ids.shape[1], device=input_ids.device)[None] < n):
        return None
    lengths, ids = n[:, 0].tolist(), input_ids.cpu()
    keys = [(tag, ids[i, :k].numpy().tobytes()) for i, k in enumerate(lengths)]
    found = {k: cache[k] for k in keys if k in cache}
    todo: dict[tuple[Any, bytes], int] = {}  # the first row of each distinct row not in the cache
    for i, k in enumerate(keys):
        if k not in found:
            todo.setdefault(k, i)
    if todo:
        rows = list(todo.values())
        width = max(lengths[i] for i in rows)
        sub = compute(input_ids[rows, :width], attention_mask[rows, :width]).cpu()
        new = {k: sub[r, : lengths[i]].clone() for r, (k, i) in enumerate(todo.items())}
        if max_rows and len(cache) + len(new) > max_rows:
            cache.clear()
        cache.update(new)
        found |= new
    return [found[k] for k in keys]


class RefLogprobFeature(torch.nn.Module):
    """A learned per-token weight on a frozen LM's log-likelihood of the token:
    f_t = (u . h_{t-1} + c) * log pi_ref(y_t | x, y_<t), with h the RM's own hidden states.

    A tiny scalar head cannot compare a written number with what its language model predicts
    there (a product of two representations); this feature hands it that comparison. ``pi_ref``
    is the LM the RM was initialised from, kept frozen; u and c start at 0, so training starts
    from the plain mean-pooled RM and BT learns where the likelihood matters (e.g. results of steps)."""

    def __init__(self, ref: PreTrainedModel, hidden_size: int) -> None:
        super().__init__()
        self.ref = ref.eval().requires_grad_(False)
        self.gate = torch.nn.Linear(hidden_size, 1)
        torch.nn.init.zeros_(self.gate.weight)
        torch.nn.init.zeros_(self.gate.bias)
        self.cache: dict[tuple[Any, bytes], torch.Tensor] | None = None  # a dict: log-likelihoods of seen rows,
        # reused (``cached_rows``; training visits each pair several times and the reference is frozen)

    def _ref_pass(self, input_ids: torch.Tensor, attention_mask: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            logp = sequence_logprobs(lm_logits(self.ref, input_ids, attention_mask)[:, :-1].float(), input_ids)
        return F.pad(logp, (1, 0))

    def ref_logprobs(self, input_ids: torch.Tensor, attention_mask: torch.Tensor) -> torch.Tensor:
        """log pi_ref(token_t | prefix) at each position t of right-padded rows, (B, T), 0 at t = 0 (and on padding
        when cached); with ``cache``, the reference runs on the rows not seen before only."""
        rows = None if self.cache is None else cached_rows(self.cache, None, input_ids, attention_mask,
                                                             self._ref_pass)
        if rows is None:
            return self._ref_pass(input_ids, attention_mask)
        T = input_ids.shape[1]
        return torch.stack([F.pad(r, (0, T - len(r))) for r in rows]).to(input_ids.device)

    def forward(self, hidden: torch.Tensor, input_ids: torch.Tensor, attention_mask: torch.Tensor) -> torch.Tensor:
        """(B, T) feature; position 0 (never a response token) is 0."""
        weight = self.gate(hidden[:, :-1].float())[..., 0]  # read at t-1, where the prediction is made
        return F.pad(weight, (1, 0)) * self.ref_logprobs(input_ids, attention_mask)

    def save(self, path: Path) -> None:
        self.ref.save_pretrained(str(path / "ref_model"))
        save_file({k: v.contiguous() for k, v in self.gate.state_dict().items()}, str(path / "gate.safetensors"))

    @classmethod
    def load(cls, path: Path) -> RefLogprobFeature:
        ref = load_causal_lm(path / "ref_model")
        feature = cls(ref, ref.config.hidden_size)
        feature.gate.load_state_dict(load_file(str(path / "gate.safetensors")))
        return feature


def pooled_scores(model: PreTrainedModel, input_ids: torch.Tensor, attention_mask: torch.Tensor,
                  response_mask: torch.Tensor, pooling: str = "last",
                  feature: RefLogprobFeature | None = None) -> torch.Tensor:
    """Scalar-head reward, shape (B,), from right-padded (B, T) inputs.

    ``last``: the head on the final (EOS) token's hidden state, the standard RM.
    ``mean``: the head on every response token's hidden state, averaged over the response
    (EOS included), plus ``feature`` per token when given (mean pooling only)."""
    if pooling not in POOLINGS or (pooling == "last" and feature is not None):
        raise ValueError(f"pooling must be one of {POOLINGS} (the log-prob feature needs 'mean'), got {pooling!r}")
    if not fast_path_supported(model):  # transformers' forward (LoRA, other architectures)
        if pooling == "last" and feature is None:
            return model(input_ids=input_ids, attention_mask=attention_mask).logits[:, 0]
        hidden = getattr(model, model.base_model_prefix)(input_ids=input_ids, attention_mask=attention_mask)[0]
    else:  # the lean forward: the same hidden states on every non-padded position
        hidden = llama_hidden(model, input_ids, attention_mask)
        if pooling == "last":  # the head on the last non-padded token (right padding: the EOS)
            last = attention_mask.cumsum(1).argmax(1)
            return model.score(hidden[torch.arange(len(last), device=hidden.device), last])[:, 0]
    per_token = model.score(hidden)[..., 0].float()  # (B, T)
    if feature is not None:
        per_token = per_token + feature(hidden, input_ids, attention_mask)
    m = response_mask.to(per_token.dtype)
    return (per_token * m).sum(1) / m.sum(1).clamp(min=1.0)


def raw_scores(model: PreTrainedModel, tokenizer: PreTrainedTokenizerFast, prompts: list[str],
               responses: list[str], batch_size: int = 256, pooling: str = "last",
               feature: RefLogprobFeature | None = None) -> np.ndarray:
    """Unnormalised reward-model scores, shape (B,). Batches are cut from the pairs sorted by length, so
    they carry little padding; the scores come back in input order."""
    model.eval()
    order = np.argsort([len(p) + len(r) for p, r in zip(prompts, responses)], kind="stable")
    out = np.zeros(len(prompts))
    with torch.no_grad():
        for i in range(0, len(prompts), batch_size):
            idx = order[i : i + batch_size]
            t = encode_pairs(tokenizer, [prompts[j] for j in idx], [responses[j] for j in idx])
            out[idx] = pooled_scores(model, *(x.to(model.device) for x in t), pooling, feature).float().cpu().numpy()
    return out


MIN_SCALE = 1e-6  # below this spread over SFT samples an RM is constant: centred, not divided


def standardization(sft_scores: np.ndarray, standardize: bool = True) -> dict[str, float | bool]:
    """How an RM's raw scores r are mapped so SFT samples score mean 0 and (with ``standardize``) standard
    deviation 1: r' = (r - mean) / scale, scale = std (population std over the SFT samples), or 1 when
    not standardising or when std < MIN_SCALE. Shape (S,) -> {mean, std, scale, standardized}."""
    mean, std = float(np.mean(sft_scores)), float(np.std(sft_scores))
    on = bool(standardize and std >= MIN_SCALE)
    return {"mean": mean, "std": std, "scale": std if on else 1.0, "standardized": on}


class RewardModel:
    """A trained Bradley-Terry reward model from a directory written by the `rm` stage, scoring
    (r - mean) / scale from ``normalization.json``: SFT samples score mean 0 and std 1 when the stage
    standardised it (the default), mean 0 only when not (or for runs written before ``scale`` existed)."""

    def __init__(self, path: str | Path, batch_size: int = 256) -> None:
        self.path = Path(path)
        self.tokenizer = load_tokenizer(self.path / "model")
        self.model = load_scalar_model(self.path / "model", self.tokenizer.pad_token_id).eval()
        norm = self.path / "normalization.json"
        meta = json.loads(norm.read_text()) if norm.exists() else {}
        self.offset, self.pooling = meta.get("mean", 0.0), meta.get("pooling", "last")
        self.scale = float(meta.get("scale", 1.0))
        self.feature = RefLogprobFeature.load(self.path).to(self.model.device) if meta.get("ref_logprob") else None
        self.batch_size = batch_size

    def __call__(self, prompts: list[str], responses: list[str]) -> np.ndarray:
        return (raw_scores(self.model, self.tokenizer, prompts, responses, self.batch_size, self.pooling,
                           self.feature) - self.offset) / self.scale


class Ensemble:
    """Several reward callables combined by ``objective`` (``pipeline.reward_spec.combine_scores``: the mean by
    default, the minimum, or mean - lam * std); ``spread`` gives their standard deviation."""

    def __init__(self, members: list, objective: str = "mean", lam: float = 0.0) -> None:
        if not members:
            raise ValueError("an ensemble needs at least one member")
        combine_scores(np.zeros((1, 1)), objective, lam)  # an unknown objective fails here, not at first use
        self.members, self.objective, self.lam = members, objective, lam

    def all_scores(self, prompts: list[str], responses: list[str]) -> np.ndarray:
        """Scores of every member, shape (M, B)."""
        return np.stack([np.asarray(m(prompts, responses), dtype=float) for m in self.members])

    def combine(self, scores: np.ndarray) -> np.ndarray:
        """The ensemble's reward from member scores (M, B) -> (B,)."""
        return combine_scores(scores, self.objective, self.lam)

    def __call__(self, prompts: list[str], responses: list[str]) -> np.ndarray:
        return self.combine(self.all_scores(prompts, responses))

    def spread(self, prompts: list[str], responses: list[str]) -> np.ndarray:
        return self.all_scores(prompts, responses).std(0)


def load_reward(run_dir: Path, spec: str) -> RewardModel | Ensemble:
    """A reward source of a run by name: ``rm_a`` (one RM of the `rm` stage) or ``rm_a+rm_b`` (an ensemble, with
    its objective: ``min:rm_a+rm_b``, ``uwo:0.5:rm_a+rm_b``)."""
    parsed = RewardSpec.parse(spec)
    names = parsed.members
    for n in names:
        if not (run_dir / "rm" / n / "normalization.json").is_file():  # written last for each RM
            raise FileNotFoundError(f"{run_dir / 'rm' / n}: reward model {n!r} not found (see the rm stage)")
    models = [RewardModel(run_dir / "rm" / n) for n in names]
    return models[0] if len(models) == 1 else Ensemble(models, parsed.objective, parsed.lam)
