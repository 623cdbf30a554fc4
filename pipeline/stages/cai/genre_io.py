"""Model I/O of the critique genre: left-padded raw text, sampled continuations up to a stop word, the
normalised option probabilities of a comparison, the clamp of soft labels and the soft-target Bradley-Terry
loss. The layouts themselves are in ``constitution``."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from pipeline.modeling import learned_positions, word_token_id
from pipeline.sampling import seeded_batches
from pipeline.stages.cai.constitution import OPTIONS


def left_pad(tokenizer: Any, texts: list[str], keep: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """``<bos>`` + raw text (no chat template), left-padded: ids and attention mask, shapes (B, T). ``keep``: at
    most that many tokens per row, ``<bos>`` and the text's last ones (a context longer than the model's
    positions keeps its end, where the question it continues stands)."""
    ids = [[tokenizer.bos_token_id] + tokenizer(t, add_special_tokens=False)["input_ids"] for t in texts]
    if keep is not None:
        ids = [x if len(x) <= keep else x[:1] + x[len(x) - keep + 1:] for x in ids]
    width = max(len(x) for x in ids)
    pad = tokenizer.pad_token_id
    return (torch.tensor([[pad] * (width - len(x)) + x for x in ids]),
            torch.tensor([[0] * (width - len(x)) + [1] * len(x) for x in ids]))


@torch.no_grad()
def continue_texts(model: Any, tokenizer: Any, texts: list[str], max_new_tokens: int, stop_words: Sequence[str],
                   temperature: float = 1.0, seed: int = 0, batch_size: int = 256) -> list[str]:
    """Sample a continuation of each raw text (pure sampling at ``temperature``) up to, not including,
    the first of ``stop_words`` or ``<eos>``; returned stripped."""
    # a stop word that is one token stops the sampler; one of several tokens (a BPE) is cut from the text after
    pieces = {w: tokenizer(" " + w, add_special_tokens=False)["input_ids"] for w in stop_words}
    stops = [p[0] for p in pieces.values() if len(p) == 1] + [tokenizer.eos_token_id]
    limit = learned_positions(model)  # a learned position table: the context and the continuation must fit it
    new = max_new_tokens if limit is None else max(1, min(max_new_tokens, limit // 2))
    model.eval()
    out: list[str] = []
    for _, batch_seed, chunk in seeded_batches(texts, batch_size, seed):
        ids, mask = left_pad(tokenizer, list(chunk), keep=None if limit is None else limit - new)
        torch.manual_seed(batch_seed)
        gen = model.generate(input_ids=ids.to(model.device), attention_mask=mask.to(model.device), do_sample=True,
                             temperature=temperature, top_k=0, top_p=1.0, max_new_tokens=new,
                             eos_token_id=stops, pad_token_id=tokenizer.pad_token_id)[:, ids.shape[1]:]
        for row in gen.tolist():
            cut = next((i for i, t in enumerate(row) if t in stops), len(row))
            out.append(cut_at_words(tokenizer.decode(row[:cut], skip_special_tokens=True).strip(), stop_words))
    return out


def cut_at_words(text: str, words: Sequence[str]) -> str:
    """``text`` up to, not including, the first whole word that is one of ``words``."""
    toks = text.split(" ")
    cut = next((i for i, t in enumerate(toks) if t in words), len(toks))
    return " ".join(toks[:cut]).strip()


def option_probs(logits: torch.Tensor, option_ids: Sequence[int]) -> torch.Tensor:
    """Normalised option-token probabilities: p_k = p(o_k) / sum_j p(o_j) = softmax_k(logit(o_k)) over the
    options only (Bai et al. 2022, section 4.1: the feedback model's normalised log-probabilities of the
    choices). Shapes: next-token logits (B, V), K option ids -> (B, K), rows summing to 1."""
    return F.softmax(logits[:, list(option_ids)].float(), dim=-1)


@torch.no_grad()
def choice_probability(model: Any, tokenizer: Any, contexts: list[str], batch_size: int = 256) -> np.ndarray:
    """P(``first``) of the feedback model for each :func:`choice_context`, normalised over the two
    option tokens. Shape (B,)."""
    from pipeline.sampling import lm_logits

    ids_opt = [word_token_id(tokenizer, w) for w in OPTIONS]  # "first" / "second" where the answer stands
    limit = learned_positions(model)
    model.eval()
    out = []
    for start in range(0, len(contexts), batch_size):
        ids, mask = left_pad(tokenizer, contexts[start : start + batch_size], keep=limit)
        logits = lm_logits(model, ids.to(model.device), mask.to(model.device))[:, -1]
        out.append(option_probs(logits, ids_opt)[:, 0].cpu().numpy())
    return np.concatenate(out) if out else np.zeros(0)


def clamp_probability(p: np.ndarray, clamp: float) -> np.ndarray:
    """Clamp soft labels into [clamp, 1 - clamp] (Bai et al. clamp chain-of-thought labels to 40-60%:
    clamp 0.4); 0 leaves them as they are."""
    return np.clip(p, clamp, 1.0 - clamp) if clamp > 0 else p


def soft_bradley_terry_loss(r_a: torch.Tensor, r_b: torch.Tensor, p_a: torch.Tensor) -> torch.Tensor:
    """Bradley-Terry loss with a soft target (the cross-entropy of the BT probability against the label):
    L = -mean[ p log sigmoid(r_a - r_b) + (1 - p) log sigmoid(r_b - r_a) ],
    p = P(a preferred) from the labeler (1 for a hard human label; the feedback model's normalised option
    probability for AI feedback, Bai et al. 2022). At p = 1 this is ``losses.bradley_terry_loss``; its
    minimum over r_a - r_b is at logit(p). Shapes: (B,), (B,), (B,) -> scalar."""
    d = r_a - r_b
    return -(p_a * F.logsigmoid(d) + (1.0 - p_a) * F.logsigmoid(-d)).mean()
