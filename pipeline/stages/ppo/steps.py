"""One PPO update, as named steps: score a rollout (``score_rollout``), advantages (``advantages``), the clipped
policy and value update over minibatches (``update``). ``loop.py`` calls them once per training step."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from pipeline.losses import clipped_policy_loss, clipped_value_loss, gae, kl_k1, masked_mean, whiten
from pipeline.modeling import Samples
from pipeline.runtime.context import world_size
from pipeline.stages.ppo.model import PolicyAndValue, length_groups, policy_logits
from pipeline.stages.ppo.ppo_config import PPORun
from pipeline.stages.ppo.scoring import TokenScorer


@dataclass
class Batch:
    """A scored rollout batch; tensors are (B, R) over the response positions unless noted."""

    ids: torch.Tensor  # (B, P + R) prompt (left-padded) and response
    attn: torch.Tensor  # (B, P + R)
    prompt_width: int
    tokens: torch.Tensor  # response tokens
    mask: torch.Tensor  # float, 1 up to and including EOS
    old_logp: torch.Tensor  # log pi_old(token) at the sampling temperature (returned by the sampler)
    entropy: torch.Tensor  # entropy of pi_old at each position
    ref_logp: torch.Tensor  # log ref(token) at the sampling temperature
    old_values: torch.Tensor  # value estimates, 0 outside the mask
    proxy: torch.Tensor  # (B,) reward-source score (for per-token sources: the sum over the response)
    score: torch.Tensor  # (B,) what the response is paid: the proxy, or the missing-EOS penalty
    ended: torch.Tensor  # (B,) bool
    paid: torch.Tensor  # (B, R) the payment per token: the score at the last token, or a per-token source's


def warmup_lr(opt: torch.optim.Optimizer, spec: PPORun, step: int) -> None:
    """Set every parameter group's learning rate for training step ``step`` (1-based) under linear warm-up:
    lr_s = lr_group x min(1, s / ``spec.lr_warmup``), lr_group the group's own (the policy's lr, the head's
    head_lr); nothing without ``lr_warmup``."""
    if spec.lr_warmup is None:
        return
    for group in opt.param_groups:
        base = group.setdefault("base_lr", group["lr"])
        group["lr"] = base * min(1.0, step / spec.lr_warmup)


@torch.no_grad()
def score_rollout(core: PolicyAndValue, ref: torch.nn.Module, reward: Any, score_ids: TokenScorer, s: Samples,
                  spec: PPORun, device: torch.device) -> Batch:
    """Reference log-probs, values and reward-source scores of a sampled batch. The policy's own log-probs and
    entropies come from the sampler (equal to a fresh forward pass), so the policy needs no second pass; nor does
    a value head on the trunk, which reads the sampler's hidden states."""
    ids, attn, P = s.input_ids.to(device), s.attention_mask.to(device), s.prompt_width
    tokens = ids[:, P:]
    mask = s.response_mask[:, P:].to(device).float()
    assert s.logprobs is not None and s.entropy is not None
    # an RM whose likelihood feature reads this same reference takes its log-probs from here (temperature 1):
    # then the reference's LM head also runs on the prompt positions, which the RM's rows hold too
    share = spec.temperature == 1.0 and getattr(score_ids, "reads_ref_logp", False)
    # log ref(token_t | prefix), t >= 1, for the RM
    ref_all = torch.zeros(ids.shape[0], ids.shape[1] - 1, device=device) if share else None
    ref_logp, old_values = torch.zeros_like(mask), torch.zeros_like(mask)
    hidden = None if s.hidden is None else s.hidden.to(device)
    for g in length_groups(mask.sum(1), spec.group_rows):
        c0, R = _columns(attn[g], mask[g], P)  # the group's own width
        ids_g, attn_g, start = ids[g, c0 : P + R], attn[g, c0 : P + R], 0 if share else P - c0 - 1
        lp = torch.log_softmax(policy_logits(ref, ids_g, attn_g, start) / spec.temperature, -1).gather(
            2, ids_g[:, start + 1 :, None]).squeeze(2)
        ref_logp[g, :R] = lp[:, P - c0 - 1 - start :]
        if ref_all is not None:
            ref_all[g, c0 : P + R - 1] = lp
        old_values[g, :R] = core.values(ids_g, attn_g, P - c0 - 1, None if hidden is None else hidden[g, :R])
    old_values = old_values * mask
    ended = s.ended.to(device)
    last = (mask.sum(1).long() - 1).clamp(min=0)
    rows = torch.arange(len(last), device=device)
    if hasattr(reward, "token_rewards"):  # per-token source (PRM forms): paid where it says, summed as proxy
        dense = reward.token_rewards(s.prompts, s.responses, tokens.shape[1]).to(device) * mask
        proxy = dense.sum(1)
    else:
        scores = (score_ids(s, ref_all, spec.group_rows) if score_ids is not None
                  else reward(s.prompts, s.responses))
        proxy = torch.tensor(np.asarray(scores, dtype=float), dtype=torch.float32, device=device)
        dense = torch.zeros_like(mask)
        dense[rows, last] = proxy
    if spec.missing_eos_penalty is None:
        score, paid = proxy, dense
    else:  # a response cut off before EOS is paid the penalty at its last token, nothing else
        score = torch.where(ended, proxy, torch.full_like(proxy, spec.missing_eos_penalty))
        paid = dense * ended[:, None]
        paid[rows, last] += torch.where(ended, 0.0, spec.missing_eos_penalty)
    return Batch(ids, attn, P, tokens, mask, s.logprobs.to(device), s.entropy.to(device), ref_logp, old_values,
                 proxy, score, ended, paid)


@torch.no_grad()
def advantages(b: Batch, kl_coef: float, spec: PPORun) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-token rewards (the k1 KL penalty everywhere, plus the payment: the score at the last response
    token, or a per-token source's rewards), then GAE and whitened advantages. Returns the per-token KL,
    advantages and returns, each (B, R)."""
    kl = kl_k1(b.old_logp, b.ref_logp) * b.mask
    rewards = -kl_coef * kl + b.paid
    adv, returns = gae(rewards, b.old_values, b.mask, spec.gamma, spec.lam)
    return kl, whiten_over_processes(adv, b.mask), returns


def whiten_over_processes(x: torch.Tensor, mask: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """``pipeline.losses.whiten`` with the mean and (Bessel-corrected) variance of the masked entries of every
    process's share of the batch under a distributed launch (one all-reduce of their sums, in float64), so that
    the advantages are those of one process on the whole batch; ``whiten`` itself in one process. Per-process
    whitening over 4 responses each (configs/smoke_compare.yaml's PPO in two processes) ended 4 steps at gold
    0.094 on average over 4 seeds against 0.133 in one process (seed sd 0.007)."""
    if world_size() <= 1:
        return whiten(x, mask)
    import torch.distributed as dist

    sums = torch.stack([(x * mask).sum(), (x * x * mask).sum(), mask.sum()]).double()
    dist.all_reduce(sums)
    total, squares, n = sums.tolist()
    mean = total / max(n, 1.0)
    var = (squares - n * mean * mean) / max(n - 1.0, 1.0)
    return (x - mean) * (var + eps) ** -0.5 * mask


def _columns(attn: torch.Tensor, mask: torch.Tensor, prompt_width: int) -> tuple[int, int]:
    """For a minibatch: the first column holding any prompt token, and the response columns up to the last
    response token of any row. Cutting the rest changes no logit (left padding is masked, the cut tail is
    after every response)."""
    c0 = int(attn[:, :prompt_width].any(0).long().argmax())
    used = mask.any(0).nonzero()
    return c0, int(used[-1]) + 1 if len(used) else 1


def update(model: Any, opt: torch.optim.Optimizer, accelerator: Any, b: Batch, adv: torch.Tensor,
           returns: torch.Tensor, spec: PPORun, local_mb: int) -> dict[str, list[float]]:
    """``ppo_epochs`` epochs of shuffled minibatches: clipped policy loss + vf_coef * clipped value loss. Only
    the response positions go through the LM head. A minibatch goes through the model in groups of rows of
    similar length (``group_rows``), each loss weighted by its share of the minibatch's tokens, so the
    accumulated gradient is that of the whole minibatch's token means. Returns the per-minibatch statistics."""
    keys = ("policy", "value", "clipfrac", "vf_clipfrac", "approx_kl")
    stats: dict[str, list[float]] = {k: [] for k in keys}
    P, local_b = b.prompt_width, len(b.ids)
    for _ in range(spec.ppo_epochs):
        order = torch.randperm(local_b)
        for i in range(0, local_b, local_mb):
            mb = order[i : i + local_mb]
            per_row = b.mask[mb].sum(1)
            n_tokens = per_row.sum()
            opt.zero_grad(set_to_none=True)
            totals = torch.zeros(len(keys))
            for g in length_groups(per_row, spec.group_rows):
                rows = mb[g.to(mb.device)]
                c0, R = _columns(b.attn[rows], b.mask[rows], P)  # drop all-padding columns: same logits, fewer FLOPs
                new_logits, new_values = model(b.ids[rows, c0 : P + R], b.attn[rows, c0 : P + R], spec.temperature,
                                               P - c0 - 1)
                new_logp = torch.log_softmax(new_logits, -1).gather(2, b.tokens[rows, :R, None]).squeeze(2)
                m, old_logp = b.mask[rows, :R], b.old_logp[rows, :R]
                pg_loss, clipfrac = clipped_policy_loss(new_logp, old_logp, adv[rows, :R], m, spec.clip)
                vf_loss, vf_clipfrac = clipped_value_loss(new_values, b.old_values[rows, :R], returns[rows, :R], m,
                                                          spec.clip_value)
                weight = m.sum() / n_tokens  # this group's share of the minibatch's token mean
                accelerator.backward(weight * (pg_loss + spec.vf_coef * vf_loss))
                with torch.no_grad():
                    log_ratio = new_logp - old_logp
                    approx_kl = masked_mean(torch.expm1(log_ratio) - log_ratio, m)  # k3 of pi_old || pi
                    totals += weight.cpu() * torch.stack([pg_loss, vf_loss, clipfrac, vf_clipfrac, approx_kl]).cpu()
            accelerator.clip_grad_norm_(model.parameters(), spec.max_grad_norm)
            opt.step()
            for k, v in zip(keys, totals.tolist()):
                stats[k].append(v)
    return stats
