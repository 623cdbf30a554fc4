"""Fast forward passes and sampling for the tiny Llama models, and the log-probabilities and KL built on them.

A lean functional Llama (the same arithmetic as transformers' LlamaModel, without its per-call overhead) serves
``lm_logits`` and a KV-cache decoder serves ``sample``; any other architecture falls back to transformers'
forward and ``generate`` (``fast_path_supported``)."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import TypeVar

import torch
import torch.nn.functional as F
from transformers import LlamaForCausalLM, LlamaForSequenceClassification, PreTrainedModel, PreTrainedTokenizerFast

from pipeline.modeling import Samples, chat_prompt, encode_prompts
from pipeline.runtime import threads

T = TypeVar("T")

# --- a lean functional Llama: the same arithmetic as transformers' LlamaModel, without its per-call overhead ---


def fast_path_supported(model: torch.nn.Module) -> bool:
    """Whether ``model`` (a causal LM or a scalar-head model) is a plain Llama our lean forward covers exactly:
    silu MLP, full multi-head attention (no GQA, no sliding window), no quantisation or adapters."""
    if not isinstance(model, (LlamaForCausalLM, LlamaForSequenceClassification)) or hasattr(model, "peft_config"):
        return False
    cfg = model.config
    return (cfg.hidden_act == "silu" and cfg.num_key_value_heads == cfg.num_attention_heads
            and not getattr(cfg, "sliding_window", None) and getattr(model, "hf_quantizer", None) is None
            and not getattr(cfg, "pretraining_tp", 1) > 1 and cfg.num_hidden_layers == len(model.model.layers)
            and not getattr(cfg, "attention_dropout", 0.0))  # the lean forward has no dropout


def _rope(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """Rotary embedding of (B, H, T, D) with cos/sin (B, 1, T, D), as transformers' ``apply_rotary_pos_emb``."""
    half = x.shape[-1] // 2
    return x * cos + torch.cat((-x[..., half:], x[..., :half]), -1) * sin


def _layer(h: torch.Tensor, layer: torch.nn.Module, cos: torch.Tensor, sin: torch.Tensor, mask: torch.Tensor,
           cache: tuple[torch.Tensor, torch.Tensor] | None = None, start: int = 0) -> torch.Tensor:
    """One Llama decoder layer on hidden states (B, T, E). With ``cache`` (K, V of shape (B, H, S, D)), the
    new keys and values are written at positions ``start:start+T`` and the queries attend to ``:start+T``."""
    a, m = layer.self_attn, layer.mlp
    B, T, E = h.shape
    D = a.head_dim
    x = F.rms_norm(h, (E,), layer.input_layernorm.weight, layer.input_layernorm.variance_epsilon)
    q = F.linear(x, a.q_proj.weight, a.q_proj.bias).view(B, T, -1, D).transpose(1, 2)
    k = F.linear(x, a.k_proj.weight, a.k_proj.bias).view(B, T, -1, D).transpose(1, 2)
    v = F.linear(x, a.v_proj.weight, a.v_proj.bias).view(B, T, -1, D).transpose(1, 2)
    q, k = _rope(q, cos, sin), _rope(k, cos, sin)
    if cache is not None:
        kc, vc = cache
        kc[:, :, start : start + T] = k
        vc[:, :, start : start + T] = v
        k, v = kc[:, :, : start + T], vc[:, :, : start + T]
    o = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, scale=a.scaling)
    h = h + F.linear(o.transpose(1, 2).reshape(B, T, -1), a.o_proj.weight, a.o_proj.bias)
    x = F.rms_norm(h, (E,), layer.post_attention_layernorm.weight, layer.post_attention_layernorm.variance_epsilon)
    gate = F.linear(x, m.gate_proj.weight, m.gate_proj.bias)
    up = F.linear(x, m.up_proj.weight, m.up_proj.bias)
    return h + F.linear(F.silu(gate) * up, m.down_proj.weight, m.down_proj.bias)


def _prefix_mask(attention_mask: torch.Tensor) -> torch.Tensor:
    """Boolean (B, 1, T, T) attention mask: causal and not on padding; every position also sees itself,
    so padded query rows stay finite (their outputs are never used)."""
    T = attention_mask.shape[1]
    causal = torch.ones(T, T, dtype=torch.bool, device=attention_mask.device).tril()
    eye = torch.eye(T, dtype=torch.bool, device=attention_mask.device)
    return ((causal & attention_mask.bool()[:, None, :]) | eye)[:, None]


def llama_hidden(model: PreTrainedModel, input_ids: torch.Tensor, attention_mask: torch.Tensor,
                 position_ids: torch.Tensor | None = None) -> torch.Tensor:
    """Final (normed) hidden states (B, T, E) of a ``fast_path_supported`` model, equal to transformers'
    ``model.model(...).last_hidden_state`` on the non-padded positions; differentiable."""
    body = model.model
    if position_ids is None:
        position_ids = (attention_mask.cumsum(1) - 1).clamp(min=0)
    h = F.embedding(input_ids, body.embed_tokens.weight)
    cos, sin = body.rotary_emb(h, position_ids)
    cos, sin = cos[:, None], sin[:, None]
    mask = _prefix_mask(attention_mask)
    for layer in body.layers:
        h = _layer(h, layer, cos, sin, mask)
    return F.rms_norm(h, (h.shape[-1],), body.norm.weight, body.norm.variance_epsilon)


def lm_logits(model: PreTrainedModel, input_ids: torch.Tensor, attention_mask: torch.Tensor,
              position_ids: torch.Tensor | None = None) -> torch.Tensor:
    """Causal-LM logits (B, T, V) with position ids from the mask: the lean path where supported, else HF's."""
    if position_ids is None:
        position_ids = (attention_mask.cumsum(1) - 1).clamp(min=0)
    if fast_path_supported(model):
        return F.linear(llama_hidden(model, input_ids, attention_mask, position_ids), model.lm_head.weight)
    return model(input_ids=input_ids, attention_mask=attention_mask, position_ids=position_ids).logits


def _draw(probs: torch.Tensor) -> torch.Tensor:
    """One index per row of ``probs`` (B, V), drawn by inverse CDF with one uniform per row: the same
    distribution as ``torch.multinomial(probs, 1)``, without V random numbers per row."""
    cdf = probs.cumsum(-1)
    u = torch.rand(probs.shape[0], 1, device=probs.device, dtype=cdf.dtype) * cdf[:, -1:]
    return torch.searchsorted(cdf, u, right=True)[:, 0].clamp_(max=probs.shape[1] - 1)


def _linear(x: torch.Tensor, w_t: torch.Tensor, b: torch.Tensor | None, h: torch.Tensor | None = None
            ) -> torch.Tensor:
    """(h +) x W^T (+ b) with W^T stored contiguous (in, out), shapes x (B, in) -> (B, out). Below ~64 rows, MKL
    multiplies by a contiguous (in, out) matrix ~3x faster than by the transposed view of an (out, in) weight,
    which ``F.linear`` uses (measured on the 2-core machine: 26 vs 78 us at 32 x 128 x 384)."""
    if h is not None:
        return torch.addmm(h if b is None else h + b, x, w_t)
    return torch.mm(x, w_t) if b is None else torch.addmm(b, x, w_t)


@dataclass(frozen=True)
class _StepWeights:
    """One decoder layer's weights for decoding one token, transposed to (in, out) and contiguous (``_linear``):
    q (pre-scaled by the attention scaling), k and v in one matrix, gate and up in another."""

    ln1: torch.Tensor
    eps1: float
    qkv: torch.Tensor  # (E, 3 H D): q * scaling, k, v
    qkv_b: torch.Tensor | None
    o: torch.Tensor  # (H D, E)
    o_b: torch.Tensor | None
    ln2: torch.Tensor
    eps2: float
    gate_up: torch.Tensor  # (E, 2 I)
    gate_up_b: torch.Tensor | None
    down: torch.Tensor  # (I, E)
    down_b: torch.Tensor | None

    @classmethod
    def of(cls, layer: torch.nn.Module) -> _StepWeights:
        a, m = layer.self_attn, layer.mlp
        q, k, v = a.q_proj, a.k_proj, a.v_proj
        qkv_b = None if q.bias is None else torch.cat([q.bias * a.scaling, k.bias, v.bias])
        cat = lambda *ls: None if ls[0].bias is None else torch.cat([x.bias for x in ls])  # noqa: E731
        t = lambda w: w.t().contiguous()  # noqa: E731
        return cls(layer.input_layernorm.weight, layer.input_layernorm.variance_epsilon,
                   t(torch.cat([q.weight * a.scaling, k.weight, v.weight])), qkv_b,
                   t(a.o_proj.weight), a.o_proj.bias, layer.post_attention_layernorm.weight,
                   layer.post_attention_layernorm.variance_epsilon,
                   t(torch.cat([m.gate_proj.weight, m.up_proj.weight])), cat(m.gate_proj, m.up_proj),
                   t(m.down_proj.weight), m.down_proj.bias)


def _step(h: torch.Tensor, w: _StepWeights, cos: torch.Tensor, sin: torch.Tensor, key_bias: torch.Tensor,
          kc: torch.Tensor, vc: torch.Tensor, at: int) -> torch.Tensor:
    """One decoder layer for one new token per row: h (B, E); cos and the signed sin (B, 1, 1, D, see
    ``_decode``); its key and value go to cache position ``at`` and it attends to cache positions ``:at+1``, plus
    ``key_bias`` (B, 1, 1, at+1) (0, or -inf on left padding)."""
    B, E = h.shape
    H, D = kc.shape[1], kc.shape[3]
    qkv = _linear(F.rms_norm(h, (E,), w.ln1, w.eps1), w.qkv, w.qkv_b).view(B, 3, H, D)
    qk = qkv[:, :2]  # rotary embedding of q and k, (B, 2, H, D): rotate_half(x) * sin = swap_halves(x) * signed sin
    qk = torch.addcmul(qk * cos, qk.unflatten(-1, (2, D // 2)).flip(-2).flatten(-2), sin)
    kc[:, :, at] = qk[:, 1]
    vc[:, :, at] = qkv[:, 2]
    att = torch.softmax(torch.matmul(qk[:, 0, :, None], kc[:, :, : at + 1].transpose(-1, -2)).add_(key_bias), -1)
    h = _linear(torch.matmul(att, vc[:, :, : at + 1]).view(B, H * D), w.o, w.o_b, h)
    gate, up = _linear(F.rms_norm(h, (E,), w.ln2, w.eps2), w.gate_up, w.gate_up_b).chunk(2, -1)
    return _linear(F.silu(gate).mul_(up), w.down, w.down_b, h)


def _decode(model: PreTrainedModel, input_ids: torch.Tensor, mask: torch.Tensor, max_new_tokens: int,
            temperature: float, eos_id: int, pad_id: int, dist: bool = False, hidden: bool = False
            ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
    """Pure sampling at ``temperature`` with a preallocated KV cache; stops once every row has emitted EOS.
    Finished rows are dropped from the batch once a quarter of it has finished. Returns response tokens,
    their log-probs and the entropies, each (B, R) with R <= max_new_tokens (pad, 0 and 0 after a row's EOS),
    with ``dist`` the log-softmax each token was drawn from, (B, R, V) (0 after EOS), else None, and with
    ``hidden`` the final normed hidden state it was computed from, (B, R, E) (0 after EOS), else None."""
    body = model.model
    B, P = input_ids.shape
    S = P + max_new_tokens
    dev = input_ids.device
    steps = torch.arange(max_new_tokens, device=dev)
    pos = torch.cat([(mask.cumsum(1) - 1).clamp(min=0), mask.sum(1, keepdim=True) + steps], 1)  # (B, S)
    h = F.embedding(input_ids, body.embed_tokens.weight)
    cos, sin = body.rotary_emb(h, pos)  # (B, S, D)
    a0 = body.layers[0].self_attn
    H = model.config.num_attention_heads
    caches = [(torch.empty(B, H, S, a0.head_dim, dtype=h.dtype, device=dev),
               torch.empty(B, H, S, a0.head_dim, dtype=h.dtype, device=dev)) for _ in body.layers]
    key_ok = torch.cat([mask.bool(), torch.ones(B, max_new_tokens, dtype=torch.bool, device=dev)], 1)
    key_bias = torch.zeros(B, 1, 1, S, dtype=h.dtype, device=dev).masked_fill_(~key_ok[:, None, None], float("-inf"))
    emb, norm_w, norm_eps = body.embed_tokens.weight, body.norm.weight, body.norm.variance_epsilon
    head_t = model.lm_head.weight.t().contiguous()  # (E, V), see _linear
    E = h.shape[-1]
    weights = [_StepWeights.of(layer) for layer in body.layers]

    # prefill: the whole left-padded prompt at once, keys and values into the cache
    mask_p = _prefix_mask(mask)
    for layer, cache in zip(body.layers, caches):
        h = _layer(h, layer, cos[:, None, :P], sin[:, None, :P], mask_p, cache, 0)
    half = sin.shape[-1] // 2
    sin = torch.cat([-sin[..., :half], sin[..., half:]], -1)  # rotate_half's sign, for _step
    cos, sin = cos[:, :, None, None], sin[:, :, None, None]  # (B, S, 1, 1, D): one position per row and step
    last = h[:, -1]
    out_tok = torch.full((B, max_new_tokens), pad_id, dtype=torch.long, device=dev)
    out_logp = torch.zeros(B, max_new_tokens, device=dev)
    out_plogp = torch.zeros(B, max_new_tokens, device=dev)  # sum_v p log p: minus the entropy
    out_dist = torch.zeros(B, max_new_tokens, head_t.shape[1], device=dev) if dist else None
    out_hidden = torch.zeros(B, max_new_tokens, E, dtype=h.dtype, device=dev) if hidden else None
    rows: torch.Tensor | slice = slice(None)  # the original rows still in the batch (all, until compacted)
    live = torch.ones(B, dtype=torch.bool, device=dev)
    n_steps = max_new_tokens
    for t in range(max_new_tokens):
        normed = F.rms_norm(last, (E,), norm_w, norm_eps)
        logits = torch.mm(normed, head_t).float()
        logp = torch.log_softmax(logits if temperature == 1.0 else logits / temperature, -1)
        probs = logp.exp()
        tok = _draw(probs)
        out_tok[rows, t] = tok  # rows finished earlier but not yet dropped are masked at the end
        out_logp[rows, t] = logp.gather(1, tok[:, None])[:, 0]
        out_plogp[rows, t] = torch.linalg.vecdot(probs, logp)
        if out_dist is not None:
            out_dist[rows, t] = logp
        if out_hidden is not None:
            out_hidden[rows, t] = normed
        live = live & (tok != eos_id)
        n_live = int(live.sum())
        if n_live == 0 or t == max_new_tokens - 1:
            n_steps = t + 1
            break
        if n_live <= 0.75 * len(live):  # compact: drop finished rows from every per-row tensor
            keep = live.nonzero()[:, 0]
            rows = keep if isinstance(rows, slice) else rows[keep]
            live, tok = live[keep], tok[keep]
            caches = [(k[keep], v[keep]) for k, v in caches]
            cos, sin, key_bias = cos[keep], sin[keep], key_bias[keep]
        last = F.embedding(tok, emb)
        at = P + t
        c, s_, bias = cos[:, at], sin[:, at], key_bias[..., : at + 1]
        for w, (kc, vc) in zip(weights, caches):
            last = _step(last, w, c, s_, bias, kc, vc, at)
    tok = out_tok[:, :n_steps]
    is_eos = tok == eos_id
    after = (is_eos.cumsum(1) - is_eos.long()) > 0
    return (tok.masked_fill(after, pad_id), out_logp[:, :n_steps].masked_fill(after, 0.0),
            out_plogp[:, :n_steps].neg().masked_fill(after, 0.0),
            None if out_dist is None else out_dist[:, :n_steps].masked_fill(after[..., None], 0.0),
            None if out_hidden is None else out_hidden[:, :n_steps].masked_fill(after[..., None], 0.0))


def _generate(model: PreTrainedModel, input_ids: torch.Tensor, mask: torch.Tensor, max_new_tokens: int,
              temperature: float, eos_id: int, pad_id: int, dist: bool = False, hidden: bool = False
              ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None, None]:
    """The same contract as ``_decode`` through transformers' ``generate`` (any causal LM), without hidden
    states (None: a caller that wants them runs a forward pass)."""
    out = model.generate(input_ids=input_ids, attention_mask=mask, do_sample=True, temperature=temperature,
                         top_k=0, top_p=1.0, max_new_tokens=max_new_tokens, pad_token_id=pad_id,
                         eos_token_id=eos_id, output_logits=True, return_dict_in_generate=True)
    resp = out.sequences[:, input_ids.shape[1]:]
    logp = torch.log_softmax(torch.stack(out.logits, 1).float() / temperature, -1)
    tok_logp = logp.gather(2, resp[..., None])[..., 0]
    ent = -(logp.exp() * logp).sum(-1)
    is_eos = resp == eos_id
    live = ~((is_eos.cumsum(1) - is_eos.long()) > 0)
    return (resp, torch.where(live, tok_logp, 0.0), torch.where(live, ent, 0.0),
            torch.where(live[..., None], logp, 0.0) if dist else None, None)


@torch.no_grad()
def sample(model: PreTrainedModel, tokenizer: PreTrainedTokenizerFast, prompts: list[str], max_new_tokens: int,
           temperature: float = 1.0, generator_seed: int = 0, backend: str = "auto", dist_logprobs: bool = False,
           hidden_states: bool = False) -> Samples:
    """Sample one response per prompt (pure sampling at ``temperature``: top-k and top-p off).

    ``backend``: "fast" (our preallocated-KV-cache decoder for plain Llama models), "generate"
    (transformers), or "auto" (fast where ``fast_path_supported``). Both draw from the same distribution
    (not the same random stream) and return the sampled tokens' log-probs and entropies; with
    ``dist_logprobs`` also the whole next-token distribution at each response position, and with
    ``hidden_states`` (fast backend; None from ``generate``) the final hidden state behind it."""
    if backend not in ("auto", "fast", "generate"):
        raise ValueError(f"backend must be 'auto', 'fast' or 'generate', got {backend!r}")
    use_fast = backend == "fast" or (backend == "auto" and fast_path_supported(model))
    if use_fast and not fast_path_supported(model):
        raise ValueError(f"backend 'fast' does not support {type(model).__name__}")
    model.eval()
    input_ids, mask = (t.to(model.device) for t in encode_prompts(tokenizer, prompts))
    torch.manual_seed(generator_seed)
    fn = _decode if use_fast else _generate
    gov = threads.governor()
    if gov is not None:  # decode steps are tiny ops: beside another job, fewer threads wait less at barriers
        gov.check()
    with torch.inference_mode():
        resp, logprobs, entropy, dist, hidden = fn(model, input_ids, mask, max_new_tokens, temperature,
                                                   tokenizer.eos_token_id, tokenizer.pad_token_id, dist_logprobs,
                                                   hidden_states)
    resp, logprobs, entropy = resp.clone(), logprobs.clone(), entropy.clone()  # plain tensors, usable in autograd
    dist, hidden = (None if x is None else x.clone() for x in (dist, hidden))
    P = input_ids.shape[1]
    is_eos = resp == tokenizer.eos_token_id
    # keep tokens up to and including the first EOS
    after_eos = (is_eos.cumsum(1) - is_eos.long()) > 0
    rmask = (~after_eos).long()
    ended = is_eos.any(1)
    texts = [t.strip() for t in tokenizer.batch_decode(resp.masked_fill(after_eos, tokenizer.pad_token_id),
                                                        skip_special_tokens=True)]
    full_mask = torch.cat([mask, rmask], 1)
    response_mask = torch.cat([torch.zeros_like(mask), rmask], 1)
    return Samples(list(prompts), texts, torch.cat([input_ids, resp], 1), full_mask, response_mask, P, ended,
                   logprobs, entropy, "fast" if use_fast else "generate", dist, hidden)


def seeded_batches(items: Sequence[T], batch_size: int, seed: int, desc: str | None = None
                   ) -> Iterator[tuple[int, int, Sequence[T]]]:
    """(start, seed + b, items[start : start + batch_size]) for batch b = 0, 1, ...: the one loop of every batched
    sampler. Each batch draws from its own seed, so a response depends on its batch's seed and contents only,
    and a run that samples the same items in the same batches draws the same responses. ``desc``: a progress bar
    (shown on a terminal only)."""
    from tqdm.auto import tqdm

    starts = range(0, len(items), batch_size)
    for b, start in enumerate(starts if desc is None else tqdm(starts, desc=desc, leave=False, disable=None)):
        yield start, seed + b, items[start : start + batch_size]


def sample_responses(model: PreTrainedModel, tokenizer: PreTrainedTokenizerFast, prompts: Sequence[str],
                     max_new_tokens: int, temperature: float, seed: int, batch_size: int, desc: str | None = None
                     ) -> list[str]:
    """One response per prompt (``sample``) in seeded batches of ``batch_size`` (``seeded_batches``)."""
    out: list[str] = []
    for _, batch_seed, chunk in seeded_batches(prompts, batch_size, seed, desc):
        out += sample(model, tokenizer, list(chunk), max_new_tokens, temperature, generator_seed=batch_seed).responses
    return out


def repeat_each(items: Sequence[T], k: int) -> list[T]:
    """Every item k times in a row (k samples per prompt): [a, a, b, b] for k = 2."""
    return [x for x in items for _ in range(k)]


def token_logits(model: PreTrainedModel, input_ids: torch.Tensor, attention_mask: torch.Tensor,
                 temperature: float = 1.0) -> torch.Tensor:
    """Logits predicting each token from its prefix, (B, T-1, V), divided by the sampling temperature.
    Position ids follow the attention mask, so left padding does not shift positions."""
    return lm_logits(model, input_ids, attention_mask)[:, :-1].float() / temperature


def sequence_logprobs(logits: torch.Tensor, input_ids: torch.Tensor) -> torch.Tensor:
    """log p(token_t | prefix) for t = 1..T-1, shape (B, T-1), from ``token_logits``."""
    return torch.gather(F.log_softmax(logits, -1), 2, input_ids[:, 1:, None]).squeeze(2)


def per_token_kl(logits_p: torch.Tensor, logits_q: torch.Tensor) -> torch.Tensor:
    """Exact KL(p(.|prefix) || q(.|prefix)) over the vocabulary at each position, (B, T-1); >= 0 (float rounding
    between two passes of equal weights can leave -1e-7, clamped)."""
    lp, lq = F.log_softmax(logits_p, -1), F.log_softmax(logits_q, -1)
    return (lp.exp() * (lp - lq)).sum(-1).clamp_min(0.0)


@torch.no_grad()
def completion_logprobs(model: PreTrainedModel, tokenizer: PreTrainedTokenizerFast, prompts: list[str],
                        responses: list[str], batch_size: int = 32) -> torch.Tensor:
    """Sequence log-probability log pi(response + EOS | chat prompt) of each pair, shape (B,). Small batches pad
    less (each is as wide as its longest row): 32 took 0.41 s for 200 pairs of the nano model, 128 took 0.66."""
    model.eval()
    out = []
    for i in range(0, len(prompts), batch_size):
        ps, rs = prompts[i : i + batch_size], responses[i : i + batch_size]
        p_ids = [tokenizer(chat_prompt(tokenizer, p), add_special_tokens=False)["input_ids"] for p in ps]
        r_ids = [tokenizer(" " + r, add_special_tokens=False)["input_ids"] + [tokenizer.eos_token_id] for r in rs]
        width = max(len(a) + len(b) for a, b in zip(p_ids, r_ids))
        pad = tokenizer.pad_token_id
        ids = torch.tensor([a + b + [pad] * (width - len(a) - len(b)) for a, b in zip(p_ids, r_ids)])
        mask = torch.tensor([[1] * (len(a) + len(b)) + [0] * (width - len(a) - len(b)) for a, b in zip(p_ids, r_ids)])
        resp = torch.tensor([[0] * len(a) + [1] * len(b) + [0] * (width - len(a) - len(b))
                             for a, b in zip(p_ids, r_ids)])
        ids, mask, resp = ids.to(model.device), mask.to(model.device), resp.to(model.device)
        logp = sequence_logprobs(token_logits(model, ids, mask), ids)
        out.append((logp * resp[:, 1:]).sum(1).cpu())
    return torch.cat(out)
