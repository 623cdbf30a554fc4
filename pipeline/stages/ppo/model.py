"""The models of the `ppo` stage: the policy and its value function in one module (a separate scalar-head model,
or a linear head on the policy's own trunk), the LoRA reference, and the forward passes on response positions."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from safetensors.torch import save_file

from pipeline.sampling import fast_path_supported, llama_hidden

VALUE_MODELS = ("separate", "shared", "probe")


def _positions(attention_mask: torch.Tensor) -> torch.Tensor:
    return (attention_mask.cumsum(1) - 1).clamp(min=0)


def lm_hidden(model: torch.nn.Module, input_ids: torch.Tensor, attention_mask: torch.Tensor) -> torch.Tensor:
    """Final (normed) hidden states (B, T, E) of a causal LM: the lean Llama forward where supported, else the
    transformers body of the (possibly PEFT-wrapped) model, adapters active."""
    if fast_path_supported(model):
        return llama_hidden(model, input_ids, attention_mask)
    base = model.get_base_model() if hasattr(model, "get_base_model") else model
    body = getattr(base, base.base_model_prefix)
    return body(input_ids=input_ids, attention_mask=attention_mask,
                position_ids=_positions(attention_mask)).last_hidden_state


def lm_head(model: torch.nn.Module, hidden: torch.Tensor) -> torch.Tensor:
    """Logits (float) of a causal LM's output layer on hidden states."""
    base = model.get_base_model() if hasattr(model, "get_base_model") else model
    return base.get_output_embeddings()(hidden).float()


def policy_logits(model: torch.nn.Module, input_ids: torch.Tensor, attention_mask: torch.Tensor, start: int = 0
                  ) -> torch.Tensor:
    """Causal-LM logits (B, T-1-start, V) at positions ``start..T-2``; the LM head runs on those positions only
    on the lean Llama path (transformers' forward otherwise: LoRA, other architectures)."""
    if fast_path_supported(model):
        return lm_head(model, llama_hidden(model, input_ids, attention_mask)[:, start:-1])
    out = model(input_ids=input_ids, attention_mask=attention_mask, position_ids=_positions(attention_mask))
    return out.logits[:, start:-1].float()


def value_estimates(value: torch.nn.Module, input_ids: torch.Tensor, attention_mask: torch.Tensor, start: int = 0
                    ) -> torch.Tensor:
    """Per-token values (B, T-1-start) of a scalar-head model at positions ``start..T-2``."""
    if fast_path_supported(value):
        hidden = llama_hidden(value, input_ids, attention_mask)
    else:
        body = getattr(value, value.base_model_prefix)  # .model (Llama, Qwen2), .transformer (GPT-2)
        hidden = body(input_ids=input_ids, attention_mask=attention_mask,
                      position_ids=_positions(attention_mask)).last_hidden_state
    return value.score(hidden[:, start:-1]).squeeze(-1).float()


def length_groups(lengths: torch.Tensor, rows: int) -> list[torch.Tensor]:
    """Row indices sorted by ``lengths`` (B,), in consecutive groups of ``rows`` (the last may be smaller); one
    group of every row in order when ``rows`` is 0 or covers them all."""
    if rows <= 0 or len(lengths) <= rows:
        return [torch.arange(len(lengths), device=lengths.device)]
    return list(torch.argsort(lengths, stable=True).split(rows))


class ValueHead(torch.nn.Module):
    """V(h) = w . h + b on the policy's final hidden states (``value_model: shared``, or ``probe`` with ``detach``:
    the value loss trains the head only, not the policy's trunk); starts at 0, so the first advantages are the
    rewards' own, as a value model that knows nothing gives."""

    FILE = "value_head.safetensors"

    def __init__(self, hidden_size: int, detach: bool = False) -> None:
        super().__init__()
        self.detach = detach
        self.score = torch.nn.Linear(hidden_size, 1)
        torch.nn.init.zeros_(self.score.weight)
        torch.nn.init.zeros_(self.score.bias)

    def forward(self, hidden: torch.Tensor) -> torch.Tensor:
        """(B, L, E) -> (B, L) float."""
        return self.score(hidden.detach() if self.detach else hidden).squeeze(-1).float()

    def save_pretrained(self, path: str | Path) -> None:
        Path(path).mkdir(parents=True, exist_ok=True)
        save_file({k: v.detach().contiguous() for k, v in self.state_dict().items()}, str(Path(path) / self.FILE))


class PolicyAndValue(torch.nn.Module):
    """Policy and value function in one module, so one optimizer and one DDP wrapper cover both. ``value`` is a
    scalar-head model of its own (``separate``: a second trunk) or a ``ValueHead`` on the policy's trunk (one
    forward gives both; ``shared``: the value loss's gradient reaches the trunk, ``probe``: it does not)."""

    def __init__(self, policy: torch.nn.Module, value: torch.nn.Module) -> None:
        super().__init__()
        self.policy, self.value = policy, value

    @property
    def on_trunk(self) -> bool:
        """The value is a head on the policy's trunk (``shared`` or ``probe``)."""
        return isinstance(self.value, ValueHead)

    def forward(self, input_ids: torch.Tensor, attention_mask: torch.Tensor, temperature: float, start: int = 0
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """Next-token logits / T (B, L, V) and values (B, L) at positions ``start..T-2`` (each predicting the
        token after it; ``start = P - 1`` gives the response positions only)."""
        if self.on_trunk:
            hidden = lm_hidden(self.policy, input_ids, attention_mask)[:, start:-1]
            return lm_head(self.policy, hidden) / temperature, self.value(hidden)
        return (policy_logits(self.policy, input_ids, attention_mask, start) / temperature,
                value_estimates(self.value, input_ids, attention_mask, start))

    def values(self, input_ids: torch.Tensor, attention_mask: torch.Tensor, start: int,
               hidden: torch.Tensor | None = None) -> torch.Tensor:
        """Values (B, L) at positions ``start..T-2``; a head on the trunk reads ``hidden`` (B, L, E) when given (the
        sampler's, ``sample(..., hidden_states=True)``), so it needs no forward pass."""
        if not self.on_trunk:
            return value_estimates(self.value, input_ids, attention_mask, start)
        if hidden is None:
            hidden = lm_hidden(self.policy, input_ids, attention_mask)[:, start:-1]
        return self.value(hidden)


class AdapterDisabled(torch.nn.Module):
    """The LoRA policy with its adapter disabled: the frozen reference, without a copy of the weights."""

    def __init__(self, peft_model: Any) -> None:
        super().__init__()
        object.__setattr__(self, "peft_model", peft_model)  # not a submodule: no parameters of its own

    @property
    def device(self) -> torch.device:
        return self.peft_model.device

    def forward(self, **kw: Any) -> Any:
        with self.peft_model.disable_adapter():
            return self.peft_model(**kw)
