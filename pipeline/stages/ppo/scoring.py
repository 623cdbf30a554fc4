"""Reward sources of the `ppo` stage: which callable pays a run, scoring RMs straight from token ids, and the
digest of the upstream artefacts a resumed run must share with the one that wrote its checkpoint."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline.modeling import Samples
from pipeline.reward_models import Ensemble, RewardModel, load_reward, pooled_scores, standardization
from pipeline.runtime.context import RunContext
from pipeline.stages.ppo.model import length_groups
from pipeline.stages.ppo.ppo_config import PPORun
from pipeline.stages.prm.models import OutcomeRewardModel, ProcessRewardModel
from pipeline.stages.prm.token_rewards import PRMTokenRewards
from pipeline.world.labelers import is_oracle, oracle_reward

TokenScorer = Any  # (Samples, ref_logp=None, group_rows=0) -> np.ndarray, or None where the reward needs text


def same_weights(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    """Whether two models hold equal tensors under equal names."""
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k].to(sa[k].device)) for k in sa)


def token_scorer(reward: Any, tokenizer: Any, ref: torch.nn.Module | None = None) -> TokenScorer:
    """Score sampled responses straight from their token ids when the reward is an RM (or an ensemble of RMs)
    sharing the policy's tokenizer: the RM input is built from the sampled ids (prompt, response without
    special tokens, EOS), exactly what ``encode_pairs`` makes from the decoded text. None otherwise.

    An RM whose log-likelihood feature reads a reference with ``ref``'s weights (the SFT model PPO's reference
    is) can take that reference's log-probs from the caller: ``score(s, ref_logp)``, ``ref_logp`` (B, P+R-1)
    log ref(token_t | prefix) at temperature 1 for t = 1..P+R-1 of ``s.input_ids``. Rows whose RM input is the
    sampled sequence unchanged (no special token inside the response, EOS sampled, not truncated) are read from
    it; the others go through the feature's own reference pass (``rewards.cached_rows``). ``group_rows`` > 0: the
    RM runs on groups of that many rows of similar length."""
    members = reward.members if isinstance(reward, Ensemble) else [reward]
    if not all(isinstance(m, RewardModel) and m.tokenizer.get_vocab() == tokenizer.get_vocab()
               and m.tokenizer.chat_template == tokenizer.chat_template for m in members):
        return None
    shares_ref = [ref is not None and m.feature is not None and same_weights(m.feature.ref, ref) for m in members]
    special = torch.tensor(sorted(tokenizer.all_special_ids))
    eos, pad = tokenizer.eos_token_id, tokenizer.pad_token_id

    def score(s: Samples, ref_logp: torch.Tensor | None = None, group_rows: int = 0, max_length: int = 128
              ) -> np.ndarray:
        P = s.prompt_width
        prompt_ok = s.attention_mask[:, :P].bool()
        resp = s.input_ids[:, P:]
        resp_ok = s.response_mask[:, P:].bool() & ~torch.isin(resp, special)
        rows, starts, known = [], [], {}  # known: RM row tokens -> log ref at each of its positions
        lp = None if ref_logp is None else ref_logp.detach().float().cpu()
        for i, (ids_p, ok_p, ids_r, ok_r) in enumerate(zip(s.input_ids[:, :P], prompt_ok, resp, resp_ok)):
            x = (ids_p[ok_p].tolist() + ids_r[ok_r].tolist())[: max_length - 1] + [eos]
            rows.append(x)
            starts.append(min(int(ok_p.sum()), len(x) - 1))
            n = int(s.response_mask[i, P:].sum())  # sampled response tokens up to and including EOS
            if lp is not None and bool(s.ended[i]) and len(x) == int(ok_p.sum()) + n:  # x is the sequence itself
                c = P - int(ok_p.sum())  # its first column (left padding before it)
                known[torch.tensor(x).numpy().tobytes()] = torch.cat([torch.zeros(1), lp[i, c : P + n - 1]])
        width = max(len(x) for x in rows)
        ids = torch.tensor([x + [pad] * (width - len(x)) for x in rows])
        mask = torch.tensor([[1] * len(x) + [0] * (width - len(x)) for x in rows])
        response = torch.tensor([[0] * st + [1] * (len(x) - st) + [0] * (width - len(x))
                                 for x, st in zip(rows, starts)])
        lengths = mask.sum(1)
        groups = length_groups(lengths, group_rows)
        out = []
        for m, reuse in zip(members, shares_ref):
            saved = m.feature.cache if m.feature is not None else None
            if reuse and known:  # the rows the caller's reference pass covers, as the feature's cache would hold
                m.feature.cache = {(None, k): v for k, v in known.items()}
            raw = torch.zeros(len(rows))
            try:
                with torch.no_grad():
                    for g in groups:  # rows of similar length together: less padding through the RM
                        w = int(lengths[g].max())
                        t = (x[g, :w].to(m.model.device) for x in (ids, mask, response))
                        raw[g] = pooled_scores(m.model.eval(), *t, m.pooling, m.feature).float().cpu()
            finally:
                if m.feature is not None:
                    m.feature.cache = saved
            out.append((raw.numpy() - m.offset) / m.scale)
        if isinstance(reward, Ensemble) and reward.objective != "mean":  # min, uwo
            return reward.combine(np.stack(out))
        return np.mean(out, 0)

    score.reads_ref_logp = any(shares_ref)  # type: ignore[attr-defined]
    return score


class Standardized:
    """A reward callable mapped as the rm stage maps its RMs: (r - mean) / scale, from scores of SFT samples."""

    def __init__(self, reward: Any, mean: float, scale: float) -> None:
        self.reward, self.mean, self.scale = reward, mean, scale

    def __call__(self, prompts: list[str], responses: list[str]) -> np.ndarray:
        return (np.asarray(self.reward(prompts, responses), dtype=float) - self.mean) / self.scale


def load_ppo_reward(spec: PPORun, out: Path, world: Any, ctx: RunContext) -> Any:
    """The run's reward source: gold or a labeler's utility (``oracle:<preset>``; oracle arms, standardised on the SFT
    evaluation samples' gold as the RMs are, ``rm.standardize``, so beta and the missing-EOS penalty mean the same), a
    prm-stage model as per-token rewards (probabilities, not standardised), or an rm-stage RM."""
    if is_oracle(spec.reward):  # gold or a labeler's own utility: labelled oracle arms
        gold_fn = oracle_reward(spec.reward, world, ctx.world.gold_weights)
        samples = out / "sft" / "samples.jsonl"
        if not samples.exists():
            return gold_fn
        rows = [json.loads(x) for x in samples.read_text().splitlines() if x.strip()]
        norm = standardization(np.array(gold_fn([r["prompt"] for r in rows], [r["response"] for r in rows])),
                               ctx.read("rm").standardize)
        return Standardized(gold_fn, float(norm["mean"]), float(norm["scale"]))
    if spec.process_reward:
        form = spec.reward_spec.arg
        prm = ProcessRewardModel(out / "prm" / spec.prm_model, world) if form != "outcome" else None
        orm = OutcomeRewardModel(out / "prm" / "orm", world) if form in ("outcome", "clipped") else None
        return PRMTokenRewards(prm, form, orm, spec.prm_threshold)
    return load_reward(out, spec.reward)


def upstream_digest(paths: list[Path]) -> str:
    """sha256 over the weights and configs (``*.safetensors``, ``*.json``) under ``paths``: what a resumed run
    must share with the one that wrote the checkpoint (SFT model, reward models)."""
    h = hashlib.sha256()
    for root in paths:
        for f in sorted(root.rglob("*")) if root.is_dir() else [root]:
            if f.is_file() and f.suffix in (".safetensors", ".json"):
                h.update(str(f.relative_to(root)).encode())
                with f.open("rb") as fh:
                    for chunk in iter(lambda: fh.read(1 << 20), b""):
                        h.update(chunk)
    return h.hexdigest()


def reward_dirs(spec: PPORun, out: Path, value_src: str) -> list[Path]:
    """The upstream directories a run reads besides SFT: its RMs or prm-stage models and the value init."""
    if spec.process_reward:
        form = spec.reward_spec.arg
        dirs = ([out / "prm" / spec.prm_model] if form != "outcome" else []) + (
            [out / "prm" / "orm"] if form in ("outcome", "clipped") else [])
    else:
        dirs = [out / "rm" / n for n in spec.reward_spec.members]
    return dirs + ([out / "rm" / value_src] if value_src != "sft" else [])
