"""Shared model primitives: the tokenizers (word-level, or byte-level BPE trained on the world's text), the
tiny-model factory (Llama, GPT-2 or Qwen2 architecture), loading (sampling: ``sampling``).

Any local Hugging Face causal-LM directory can stand in for the tiny models: everything
here goes through ``AutoTokenizer`` / ``AutoModelFor*`` and the tokenizer's chat template.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
from transformers import (
    AutoModelForCausalLM,
    AutoModelForSequenceClassification,
    AutoTokenizer,
    GPT2Config,
    LlamaConfig,
    LlamaForCausalLM,
    LlamaForSequenceClassification,
    PretrainedConfig,
    PreTrainedModel,
    PreTrainedTokenizerFast,
    Qwen2Config,
)

ARCHITECTURES = ("llama", "gpt2", "qwen2")  # pretrain.architecture
SPECIALS = {"pad_token": "<pad>", "bos_token": "<bos>", "eos_token": "<eos>", "unk_token": "<unk>"}
# The generation tags let TRL build assistant-token masks (assistant_only_loss=True).
CHAT_TEMPLATE = (
    "{{ bos_token }}{% for m in messages %}"
    "{% if m['role'] == 'user' %}user : {{ m['content'] }} "
    "{% elif m['role'] == 'assistant' %}assistant : {% generation %}{{ m['content'] }}{{ eos_token }}"
    "{% endgeneration %} {% endif %}{% endfor %}"
    "{% if add_generation_prompt %}assistant :{% endif %}"
)


@dataclass(frozen=True)
class ModelSize:
    """A named tiny Llama shape."""

    hidden: int
    layers: int
    heads: int
    intermediate: int


SIZES: dict[str, ModelSize] = {
    "nano": ModelSize(64, 2, 4, 256),  # 0.14M parameters (with the world vocabulary)
    "micro": ModelSize(128, 2, 4, 512),  # 0.54M
    "mini": ModelSize(128, 4, 4, 512),  # 1.07M
    "small": ModelSize(192, 4, 6, 768),  # 2.4M
    "base": ModelSize(256, 6, 8, 1024),  # 6.3M
}


def build_tokenizer(vocabulary: list[str], max_length: int = 128) -> PreTrainedTokenizerFast:
    """A word-level fast tokenizer over a closed vocabulary, with pad/bos/eos/unk and a chat template.
    Words split on whitespace and decode joined by single spaces, so encode(decode(ids)) == ids."""
    vocab = {tok: i for i, tok in enumerate(list(SPECIALS.values())
                                            + [w for w in vocabulary if w not in SPECIALS.values()])}
    core = Tokenizer(models.WordLevel(vocab=vocab, unk_token=SPECIALS["unk_token"]))
    core.pre_tokenizer = pre_tokenizers.WhitespaceSplit()
    core.decoder = decoders.WordPiece(prefix="##", cleanup=False)  # joins words with spaces
    tok = PreTrainedTokenizerFast(tokenizer_object=core, model_max_length=max_length, **SPECIALS)
    tok.chat_template = CHAT_TEMPLATE
    return tok


def build_bpe_tokenizer(texts: list[str], vocab_size: int = 512, max_length: int = 128) -> PreTrainedTokenizerFast:
    """A byte-level BPE tokenizer (GPT-2's pre-tokenizer and decoder) trained on ``texts``, with the word
    tokenizer's special tokens and chat template. Words carry their leading space ("Ġstep"), so a response
    decodes to the same space-separated words it was written with (after ``strip``); words the merges did not
    reach are several tokens, and any byte string can be encoded (no unknown token is ever produced)."""
    core = Tokenizer(models.BPE())
    core.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    core.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(vocab_size=vocab_size, special_tokens=list(SPECIALS.values()), show_progress=False,
                                  initial_alphabet=pre_tokenizers.ByteLevel.alphabet())
    core.train_from_iterator(texts, trainer=trainer)
    tok = PreTrainedTokenizerFast(tokenizer_object=core, model_max_length=max_length, **SPECIALS)
    tok.chat_template = CHAT_TEMPLATE
    return tok


def word_token_id(tokenizer: PreTrainedTokenizerFast, word: str) -> int:
    """The id of the (first) token a word gets where it follows a space in running text: the word itself for the
    word-level tokenizer, its "Ġword" piece (or the first piece of it) for a byte-level BPE."""
    return tokenizer(" " + word, add_special_tokens=False)["input_ids"][0]


def position_limit(model: PreTrainedModel) -> int:
    """The positions a model was built for (``max_position_embeddings``, GPT-2's ``n_positions``): a context and
    its continuation must fit in them (GPT-2's learned position table has no entry beyond)."""
    cfg = model.config
    return int(getattr(cfg, "max_position_embeddings", None) or getattr(cfg, "n_positions", None) or 10**6)


def learned_positions(model: PreTrainedModel) -> int | None:
    """The size of a model's learned position table (GPT-2's ``n_positions``), past which it cannot read; None for
    rotary models (Llama, Qwen2), which run past their configured length."""
    n = getattr(getattr(model, "config", None), "n_positions", None)
    return None if n is None else int(n)


def load_tokenizer(path: str | Path) -> PreTrainedTokenizerFast:
    """Load a tokenizer saved with ``save_pretrained`` (ours or any local HF one)."""
    tok = AutoTokenizer.from_pretrained(str(path))
    if tok.pad_token is None:
        tok.pad_token = tok.eos_token
    if tok.chat_template is None:
        tok.chat_template = CHAT_TEMPLATE
    return tok


def model_config(size: str, tokenizer: PreTrainedTokenizerFast, max_positions: int = 128,
                 architecture: str = "llama") -> PretrainedConfig:
    """The transformers config of a named size for this tokenizer, in one of ``ARCHITECTURES`` (GPT-2: learned
    positions, LayerNorm, GELU MLP of the same width, dropout off; Qwen2: Llama with q/k/v biases)."""
    if size not in SIZES:
        raise ValueError(f"model.size {size!r} unknown; choose from {sorted(SIZES)}")
    if architecture not in ARCHITECTURES:
        raise ValueError(f"architecture {architecture!r} unknown; choose from {ARCHITECTURES}")
    s = SIZES[size]
    ids = dict(pad_token_id=tokenizer.pad_token_id, bos_token_id=tokenizer.bos_token_id,
               eos_token_id=tokenizer.eos_token_id, num_labels=1, tie_word_embeddings=True)
    if architecture == "gpt2":
        return GPT2Config(vocab_size=len(tokenizer), n_positions=max_positions, n_embd=s.hidden, n_layer=s.layers,
                          n_head=s.heads, n_inner=s.intermediate, resid_pdrop=0.0, embd_pdrop=0.0, attn_pdrop=0.0,
                          summary_first_dropout=0.0, **ids)
    if architecture == "qwen2":
        return Qwen2Config(vocab_size=len(tokenizer), hidden_size=s.hidden, num_hidden_layers=s.layers,
                           num_attention_heads=s.heads, num_key_value_heads=s.heads, intermediate_size=s.intermediate,
                           max_position_embeddings=max_positions, attention_dropout=0.0, use_sliding_window=False,
                           **ids)
    return LlamaConfig(
        vocab_size=len(tokenizer), hidden_size=s.hidden, num_hidden_layers=s.layers, num_attention_heads=s.heads,
        num_key_value_heads=s.heads, intermediate_size=s.intermediate, max_position_embeddings=max_positions,
        tie_word_embeddings=True, attention_dropout=0.0, pad_token_id=tokenizer.pad_token_id,
        bos_token_id=tokenizer.bos_token_id, eos_token_id=tokenizer.eos_token_id, num_labels=1,
    )


def build_model(size: str, tokenizer: PreTrainedTokenizerFast, scalar_head: bool = False,
                seed: int = 0, architecture: str = "llama") -> PreTrainedModel:
    """A freshly initialised tiny model (Llama by default): causal LM, or scalar head (reward/value) from the
    same config."""
    torch.manual_seed(seed)
    cfg = model_config(size, tokenizer, architecture=architecture)
    if architecture == "llama":  # as before the other architectures existed
        return LlamaForSequenceClassification(cfg) if scalar_head else LlamaForCausalLM(cfg)
    return (AutoModelForSequenceClassification if scalar_head else AutoModelForCausalLM).from_config(cfg)


def load_causal_lm(path: str | Path) -> PreTrainedModel:
    """Load a causal LM from a local directory (safetensors, no remote code)."""
    return AutoModelForCausalLM.from_pretrained(str(path), use_safetensors=True, trust_remote_code=False)


def load_scalar_model(path: str | Path, pad_token_id: int | None = None) -> PreTrainedModel:
    """Load a scalar-head model, or initialise one from a causal-LM directory (a new ``score`` head)."""
    model = AutoModelForSequenceClassification.from_pretrained(str(path), num_labels=1, use_safetensors=True,
                                                               trust_remote_code=False)
    if model.config.pad_token_id is None:
        model.config.pad_token_id = pad_token_id
    return model


def n_parameters(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def chat_prompt(tokenizer: PreTrainedTokenizerFast, prompt: str) -> str:
    """The prompt as the model sees it, ending where the assistant's reply starts."""
    return tokenizer.apply_chat_template([{"role": "user", "content": prompt}], tokenize=False,
                                         add_generation_prompt=True)


def encode_prompts(tokenizer: PreTrainedTokenizerFast, prompts: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
    """Left-padded prompt ids and attention mask, shapes (B, P)."""
    ids = tokenizer([chat_prompt(tokenizer, p) for p in prompts], add_special_tokens=False)["input_ids"]
    width = max(len(x) for x in ids)
    pad = tokenizer.pad_token_id
    input_ids = torch.tensor([[pad] * (width - len(x)) + x for x in ids])
    mask = torch.tensor([[0] * (width - len(x)) + [1] * len(x) for x in ids])
    return input_ids, mask


@dataclass
class Samples:
    """Sampled responses with the token tensors needed to score them again."""

    prompts: list[str]
    responses: list[str]
    input_ids: torch.Tensor  # (B, P + R) prompt (left-padded) then response (right-padded)
    attention_mask: torch.Tensor  # (B, P + R)
    response_mask: torch.Tensor  # (B, P + R) 1 on response tokens up to and including EOS
    prompt_width: int
    ended: torch.Tensor  # (B,) bool, the response stopped with EOS
    logprobs: torch.Tensor | None = None  # (B, R) log pi(sampled token | prefix) at temperature T, 0 after EOS
    entropy: torch.Tensor | None = None  # (B, R) entropy of pi(.|prefix) at temperature T, 0 after EOS
    backend: str = "generate"  # "fast" (our KV-cache decoder) or "generate" (transformers)
    dist_logprobs: torch.Tensor | None = None  # (B, R, V) log pi(.|prefix) at temperature T at every response
    # position (``sample(..., dist_logprobs=True)``; 0 after EOS): the policy's side of an exact KL, no second pass
    hidden: torch.Tensor | None = None  # (B, R, E) the final normed hidden state each response token was drawn
    # from (``sample(..., hidden_states=True)``, fast backend only; 0 after EOS): what a value head on the trunk reads

