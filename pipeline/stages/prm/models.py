"""Process and outcome reward models (Cobbe et al. 2021; Lightman et al. 2023, "Let's verify step by step").

A process reward model (PRM) puts a probability on each segment of a worked solution (``labels``), read by one
token-classification logit at the segment's last token (its "."); an outcome reward model (ORM) puts one
probability on the whole solution, read at the EOS token. Both are a standard
``AutoModelForTokenClassification`` with one label over the SFT backbone, so ``from_pretrained`` reloads them.
"""

from __future__ import annotations

import hashlib
import weakref
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F
from transformers import AutoConfig, AutoModelForTokenClassification, PreTrainedModel, PreTrainedTokenizerFast

from pipeline.modeling import chat_prompt, load_tokenizer
from pipeline.reward_models import RefLogprobFeature, cached_rows
from pipeline.sampling import lm_logits, sequence_logprobs
from pipeline.stages.prm.labels import AGGREGATES, EOS, aggregate, segment_ends
from pipeline.world import WorldData, analyze, parse_prompt

# ----------------------------------------------------------------------------- encoding and models

Encoded = tuple[np.ndarray, np.ndarray, np.ndarray, int, np.ndarray]  # ids + EOS, token starts, ends, head, words
# Encodings by (tokenizer, prompt, response, max_length): the stage encodes the same solutions for every verifier it
# trains and every pool read (a tokenizer call with offsets and a chat-template render per row each time); an
# encoding depends on the text and the tokenizer only, so the tensors built from it are the same ints.
_ENCODED: dict[tuple[str, str, str, int], Encoded] = {}
ENCODED_ROWS = 300_000  # rows kept (~0.5 GB at worst); a cache that would grow past it is emptied first
_STARTS: dict[tuple[str, str], int] = {}
_TOKENIZER_KEYS: weakref.WeakKeyDictionary[Any, str] = weakref.WeakKeyDictionary()


def tokenizer_key(tokenizer: PreTrainedTokenizerFast) -> str:
    """A digest of what encodes a row: the tokenizer's model, vocabulary and chat template, and its EOS id."""
    if tokenizer not in _TOKENIZER_KEYS:
        blob = f"{tokenizer.backend_tokenizer.to_str()}\0{tokenizer.chat_template}\0{tokenizer.eos_token_id}"
        _TOKENIZER_KEYS[tokenizer] = hashlib.sha1(blob.encode()).hexdigest()
    return _TOKENIZER_KEYS[tokenizer]


def _encode(tokenizer: PreTrainedTokenizerFast, key: str, prompt: str, response: str, max_length: int) -> Encoded:
    k = (key, prompt, response, max_length)
    if k not in _ENCODED:
        head = chat_prompt(tokenizer, prompt) + " "
        enc = tokenizer(head + response, add_special_tokens=False, return_offsets_mapping=True)
        x = enc["input_ids"][: max_length - 1] + [tokenizer.eos_token_id]
        offsets = enc["offset_mapping"][: len(x) - 1]
        words = response.split(" ")  # the world's text is single-spaced
        word_end = np.cumsum([0] + [len(w) + 1 for w in words])[:-1] + np.array([len(w) for w in words]) - 1
        if len(_ENCODED) >= ENCODED_ROWS:
            _ENCODED.clear()
        _ENCODED[k] = (np.array(x, dtype=np.int64), np.array([a for a, _ in offsets], dtype=np.int64),
                       np.array([b for _, b in offsets], dtype=np.int64), len(head), word_end)
    return _ENCODED[k]


def encode_segments(tokenizer: PreTrainedTokenizerFast, prompts: Sequence[str], responses: Sequence[str],
                    word_ends: Sequence[Sequence[int]], max_length: int = 128
                    ) -> tuple[torch.Tensor, torch.Tensor, list[list[int]]]:
    """Chat prompt + " " + response + EOS, right-padded (the ids of ``pipeline.reward_models.encode_pairs``),
    and per row the token index of each word in ``word_ends`` (``EOS``: the EOS token). Positions cut
    off by truncation are dropped from the end of their row."""
    key = tokenizer_key(tokenizer)
    ids, positions = [], []
    for p, r, ends in zip(prompts, responses, word_ends):
        x, starts, stops, head, word_end = _encode(tokenizer, key, p, r, max_length)
        c = head + word_end[[e for e in ends if e != EOS]]  # each word's last character
        t = np.searchsorted(starts, c, side="right") - 1  # the token holding it
        found = (t >= 0) & (stops[np.maximum(t, 0)] > c) if len(c) else np.zeros(0, dtype=bool)
        row, j = [], 0
        for e in ends:
            if e == EOS:
                row.append(len(x) - 1)
                continue
            if not found[j]:
                break  # truncated away
            row.append(int(t[j]))
            j += 1
        ids.append(x)
        positions.append(row)
    width = max(len(x) for x in ids)
    input_ids = np.full((len(ids), width), tokenizer.pad_token_id, dtype=np.int64)
    mask = np.zeros((len(ids), width), dtype=np.int64)
    for i, x in enumerate(ids):
        input_ids[i, : len(x)] = x
        mask[i, : len(x)] = 1
    return torch.from_numpy(input_ids), torch.from_numpy(mask), positions


RESIDUAL_OUT = ("o_proj", "down_proj", "c_proj")  # the last projection of a residual branch (Llama, Qwen2, GPT-2)


def init_token_classifier(path: str | Path, seed: int = 0, extra_layers: int = 0) -> PreTrainedModel:
    """A one-label token-classification model from a causal-LM (or PRM) directory; a new head is
    seeded by ``seed``. Dropout off, as in the Bradley-Terry RMs. With ``extra_layers`` k, k new transformer
    layers go on top of the backbone's with their residual branches' output projections at zero, so the model
    starts as the backbone (a verifier deeper than its generator: the new layers can read the backbone's top-layer
    prediction of each token, which no layer of the backbone itself sees)."""
    torch.manual_seed(seed)
    config = AutoConfig.from_pretrained(str(path), num_labels=1, classifier_dropout=0.0)
    base = config.num_hidden_layers
    if extra_layers:
        config.num_hidden_layers = base + extra_layers
        if hasattr(config, "layer_types") and config.layer_types:  # per-layer attention kinds (Qwen2)
            config.layer_types = list(config.layer_types) + [config.layer_types[-1]] * extra_layers
    model = AutoModelForTokenClassification.from_pretrained(str(path), config=config, use_safetensors=True,
                                                            trust_remote_code=False)
    if extra_layers:
        zeroed = 0
        with torch.no_grad():
            for name, param in model.named_parameters():
                parts = name.split(".")
                layer = next((int(x) for x in parts if x.isdigit()), -1)
                if layer >= base and any(r in parts for r in RESIDUAL_OUT):
                    param.zero_()
                    zeroed += 1
        if not zeroed:
            raise ValueError(f"{path}: no residual output projection ({', '.join(RESIDUAL_OUT)}) found to zero")
    return model


class SegmentLikelihood(RefLogprobFeature):
    """A learned weight on a frozen LM's log-likelihood of each segment: z_j += (u . h_j + c) * l_j, with
    l_j = sum_t log pi_ref(y_t | y_<t) over the tokens after the previous segment's end through segment j's
    end (the ORM's one segment: the whole response and EOS). Our tiny scalar heads never learned to check
    the arithmetic their own LM knows (README); this is ``pipeline.reward_models.RefLogprobFeature`` summed per
    segment. u and c start at 0, so training starts from the plain head."""

    # The frozen reference's cumulative log-likelihoods per (reference weights, row tokens): training draws the
    # same solutions again and again, and the prm stage scores one pool with several models that share their
    # reference (the SFT model), so each row's pass is done once. Rows are right-padded (``encode_segments``): a
    # row's values depend on its own tokens only.
    _cache: ClassVar[dict[tuple[str, bytes], torch.Tensor]] = {}
    CACHE_ROWS: ClassVar[int] = 200_000  # rows kept (~60 MB at worst)

    def _ref_key(self) -> str:
        if not hasattr(self, "_ref_digest"):
            h = hashlib.sha1()
            for t in self.ref.state_dict().values():
                h.update(t.detach().cpu().contiguous().numpy().tobytes())
            self._ref_digest = h.hexdigest()
        return self._ref_digest

    def _ref_cumulative(self, input_ids: torch.Tensor, attention_mask: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            logits = lm_logits(self.ref, input_ids, attention_mask)[:, :-1].float()
            return F.pad(sequence_logprobs(logits, input_ids), (1, 0)).cumsum(1)

    def cumulative_logprobs(self, input_ids: torch.Tensor, attention_mask: torch.Tensor) -> torch.Tensor:
        """(B, T): sum of log pi_ref(y_s | y_<s) over s <= t (constant after a row's last token); rows seen
        before come from the cache, the others from one reference pass over just them."""
        rows = cached_rows(self._cache, self._ref_key(), input_ids, attention_mask, self._ref_cumulative,
                           self.CACHE_ROWS)
        if rows is None:  # not right-padded: no per-row cache
            return self._ref_cumulative(input_ids, attention_mask)
        T = input_ids.shape[1]
        return torch.stack([F.pad(r, (0, T - len(r)), value=float(r[-1]) if len(r) else 0.0)
                            for r in rows]).to(input_ids.device)

    def forward(  # type: ignore[override]
            self, hidden: torch.Tensor, input_ids: torch.Tensor, attention_mask: torch.Tensor,
            positions: list[list[int]], starts: list[int]) -> list[torch.Tensor]:
        cum = self.cumulative_logprobs(input_ids, attention_mask)  # (B, T): sum of log p up to t
        out = []
        for i, pos in enumerate(positions):
            p = torch.tensor(pos, dtype=torch.long, device=cum.device)
            prev = torch.tensor([starts[i] - 1] + pos[:-1], dtype=torch.long, device=cum.device)
            out.append(self.gate(hidden[i, p].float())[:, 0] * (cum[i, p] - cum[i, prev]))
        return out

    @classmethod
    def load(cls, path: Path) -> SegmentLikelihood | None:  # type: ignore[override]
        """The saved feature, or None where the model was trained without one."""
        return super().load(path) if (path / "gate.safetensors").is_file() else None  # type: ignore[return-value]


def response_starts(tokenizer: PreTrainedTokenizerFast, prompts: Sequence[str]) -> list[int]:
    """Token index of each response's first token in ``encode_segments``' rows (each prompt's once per tokenizer)."""
    key = tokenizer_key(tokenizer)
    for p in prompts:
        if (key, p) not in _STARTS:
            _STARTS[(key, p)] = len(tokenizer(chat_prompt(tokenizer, p), add_special_tokens=False)["input_ids"])
    return [_STARTS[(key, p)] for p in prompts]


def position_logits(model: PreTrainedModel, input_ids: torch.Tensor, attention_mask: torch.Tensor,
                    positions: list[list[int]], feature: SegmentLikelihood | None = None,
                    starts: list[int] | None = None) -> list[torch.Tensor]:
    """The head's logit at each listed position (plus ``feature`` when given), one 1-d tensor per row."""
    hidden = getattr(model, model.base_model_prefix)(input_ids=input_ids, attention_mask=attention_mask)[0]
    head = model.score if hasattr(model, "score") else model.classifier  # Llama / Qwen2 name it score, GPT-2 classifier
    logits = head(model.dropout(hidden))[..., 0].float()  # (B, T)
    out = [logits[i, torch.tensor(pos, dtype=torch.long, device=logits.device)] for i, pos in enumerate(positions)]
    if feature is None:
        return out
    assert starts is not None
    return [z + f for z, f in zip(out, feature(hidden, input_ids, attention_mask, positions, starts))]


def label_loss(logits: list[torch.Tensor], targets: list[list[float]]) -> torch.Tensor:
    """Binary cross-entropy over every labelled position of the batch (soft targets allowed):
    L = -mean_j [y_j log sigmoid(z_j) + (1 - y_j) log(1 - sigmoid(z_j))]."""
    z = torch.cat([lg[: len(t)] for lg, t in zip(logits, targets)])
    y = torch.tensor([v for lg, t in zip(logits, targets) for v in t[: len(lg)]], dtype=z.dtype, device=z.device)
    return F.binary_cross_entropy_with_logits(z, y)


class _Scorer:
    """Shared loading and batched scoring of a saved token-classification reward model."""

    def __init__(self, path: str | Path, world: WorldData, batch_size: int = 256) -> None:
        self.path, self.world, self.batch_size = Path(path), world, batch_size
        self.tokenizer = load_tokenizer(self.path)
        self.model = AutoModelForTokenClassification.from_pretrained(str(self.path), use_safetensors=True).eval()
        self.feature = SegmentLikelihood.load(self.path)

    def _parse(self, prompts: Sequence[str], responses: Sequence[str]) -> tuple[list[list[int]], list[bool]]:
        ends, answered = [], []
        for p, r in zip(prompts, responses):
            a = analyze(r, parse_prompt(p, self.world), self.world)
            ends.append(segment_ends(r, a, self.world))
            answered.append(a.answer is not None)
        return ends, answered

    @torch.no_grad()
    def probs_at(self, prompts: Sequence[str], responses: Sequence[str], word_ends: Sequence[Sequence[int]]
                 ) -> list[np.ndarray]:
        out: list[np.ndarray] = []
        for i in range(0, len(prompts), self.batch_size):
            sl = slice(i, i + self.batch_size)
            ids, mask, pos = encode_segments(self.tokenizer, prompts[sl], responses[sl], word_ends[sl])
            dev = self.model.device
            z = position_logits(self.model, ids.to(dev), mask.to(dev), pos, self.feature,
                                response_starts(self.tokenizer, prompts[sl]))
            out += [torch.sigmoid(x).cpu().numpy() for x in z]
        return out


class ProcessRewardModel(_Scorer):
    """A PRM as a reward callable ``(prompts, responses) -> scores``: the ``aggregate`` of its segment
    probabilities, 0 for a response without a final answer; ``step_scores`` gives the probabilities."""

    def __init__(self, path: str | Path, world: WorldData, aggregate: str = "product", batch_size: int = 256) -> None:
        if aggregate not in AGGREGATES:
            raise ValueError(f"aggregate must be one of {AGGREGATES}, got {aggregate!r}")
        super().__init__(path, world, batch_size)
        self.how = aggregate

    def step_scores(self, prompts: Sequence[str], responses: Sequence[str]) -> list[np.ndarray]:
        """Per response, P(segment correct) for each step and the answer sentence."""
        ends, _ = self._parse(prompts, responses)
        return self.probs_at(prompts, responses, ends)

    def __call__(self, prompts: Sequence[str], responses: Sequence[str]) -> np.ndarray:
        ends, answered = self._parse(prompts, responses)
        probs = self.probs_at(prompts, responses, ends)
        return np.array([aggregate(p, self.how) if ok else 0.0 for p, ok in zip(probs, answered)])


class OutcomeRewardModel(_Scorer):
    """An ORM as a reward callable: P(final answer correct) read at the EOS token."""

    def __call__(self, prompts: Sequence[str], responses: Sequence[str]) -> np.ndarray:
        return np.array([float(p[0]) for p in self.probs_at(prompts, responses, [[EOS]] * len(prompts))])

