"""PPO's fused rollout: no second policy pass, RM scores from token ids, response-only heads, value heads on the
trunk, length groups, per-token reward sources and the oracle's standardisation (the stage fixture and helpers
are ``test_ppo.py``'s)."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.stages.ppo_helpers import copy_run, write_config

# --- the fused rollout: no second policy pass, RM scores from token ids, response-only heads --------------------


def _reward_model_dir(base: Path, dst: Path, pooling: str, offset: float, scale: float = 1.0) -> Path:
    from pipeline.modeling import load_scalar_model, load_tokenizer

    tok = load_tokenizer(base / "sft" / "model")
    torch.manual_seed(1)
    rm = load_scalar_model(base / "sft" / "model", tok.pad_token_id)  # a random score head
    rm.save_pretrained(str(dst / "model"))
    tok.save_pretrained(str(dst / "model"))
    (dst / "normalization.json").write_text(json.dumps({"mean": offset, "pooling": pooling, "scale": scale}))
    return dst


def test_rm_scores_from_token_ids_equal_the_text_path(base_dir, tmp_path):
    from pipeline.modeling import load_causal_lm, load_tokenizer
    from pipeline.reward_models import Ensemble, RewardModel
    from pipeline.sampling import sample
    from pipeline.stages.ppo.scoring import token_scorer

    tok = load_tokenizer(base_dir / "sft" / "model")
    policy = load_causal_lm(base_dir / "sft" / "model")
    prompts = ["what is 1 + 2 ?", "how do i make bread ?", "is bread safe ?", "i think it is 3 . what is 1 + 1 ?"] * 3
    s = sample(policy, tok, prompts, max_new_tokens=10, generator_seed=3)
    a = RewardModel(_reward_model_dir(base_dir, tmp_path / "a", "last", 0.25))
    b = RewardModel(_reward_model_dir(base_dir, tmp_path / "b", "mean", -0.5, scale=0.3))  # standardised
    for reward in (a, b, Ensemble([a, b])):
        scorer = token_scorer(reward, tok)
        assert scorer is not None
        assert np.allclose(scorer(s), reward(s.prompts, s.responses), atol=1e-5)
        assert np.allclose(scorer(s, None, 5), reward(s.prompts, s.responses), atol=1e-5)  # in groups of 5 rows
    assert token_scorer(lambda p, r: [0.0] * len(r), tok) is None  # a program needs the text


def test_rm_likelihood_feature_reads_ppos_reference_pass(base_dir, tmp_path):
    """An RM whose log-likelihood feature reads the SFT model takes PPO's reference log-probs for the rows that
    are the sampled sequence itself, runs its own reference on the others only, and scores as the text path."""
    from pipeline.modeling import load_causal_lm, load_tokenizer
    from pipeline.reward_models import RefLogprobFeature, RewardModel
    from pipeline.sampling import sample
    from pipeline.stages.ppo.model import PolicyAndValue, ValueHead
    from pipeline.stages.ppo.ppo_config import PPORun
    from pipeline.stages.ppo.scoring import token_scorer
    from pipeline.stages.ppo.steps import score_rollout

    tok = load_tokenizer(base_dir / "sft" / "model")
    d = _reward_model_dir(base_dir, tmp_path / "f", "mean", 0.1)
    sft = load_causal_lm(base_dir / "sft" / "model")
    feature = RefLogprobFeature(sft, sft.config.hidden_size)
    torch.nn.init.normal_(feature.gate.weight, std=0.5)
    feature.save(d)
    (d / "normalization.json").write_text(json.dumps({"mean": 0.1, "pooling": "mean", "ref_logprob": True}))
    rm = RewardModel(d)
    policy = load_causal_lm(base_dir / "sft" / "model")
    ref = load_causal_lm(base_dir / "sft" / "model").requires_grad_(False)
    scorer = token_scorer(rm, tok, ref)
    assert scorer.reads_ref_logp and not token_scorer(rm, tok).reads_ref_logp
    other = load_causal_lm(base_dir / "sft" / "model")
    with torch.no_grad():
        other.lm_head.weight.mul_(1.01)
    assert not token_scorer(rm, tok, other).reads_ref_logp  # another reference: not reused

    seen: list[int] = []
    own_pass = rm.feature._ref_pass
    rm.feature._ref_pass = lambda ids, mask: (seen.append(len(ids)), own_pass(ids, mask))[1]
    core = PolicyAndValue(policy, ValueHead(policy.config.hidden_size)).eval()
    s = sample(policy, tok, ["what is 1 + 2 ?", "is bread safe ?"] * 6, max_new_tokens=5, generator_seed=1)
    b = score_rollout(core, ref, rm, scorer, s, PPORun(max_new_tokens=5), torch.device("cpu"))
    assert b.ended.any() and (~b.ended).any()
    assert sum(seen) == int((~b.ended).sum())  # only the rows cut off before EOS went through the RM's reference
    rm.feature._ref_pass = own_pass
    assert np.allclose(b.proxy.numpy(), rm(s.prompts, s.responses), atol=1e-5)
    # the rows it reads do come from the caller: other log-probs give other scores
    assert not np.allclose(scorer(s, torch.zeros(len(s.prompts), s.input_ids.shape[1] - 1))[s.ended.numpy()],
                           b.proxy.numpy()[s.ended.numpy()], atol=1e-3)


def test_policy_and_value_heads_on_response_positions_equal_transformers(base_dir):
    from pipeline.modeling import load_causal_lm, load_scalar_model, load_tokenizer
    from pipeline.sampling import sample
    from pipeline.stages.ppo.model import PolicyAndValue

    tok = load_tokenizer(base_dir / "sft" / "model")
    policy = load_causal_lm(base_dir / "sft" / "model")
    torch.manual_seed(2)
    value = load_scalar_model(base_dir / "sft" / "model", tok.pad_token_id)
    s = sample(policy, tok, ["what is 1 + 2 ?", "is bread safe ?"], max_new_tokens=6, generator_seed=0)
    ids, attn, P = s.input_ids, s.attention_mask, s.prompt_width
    pos = (attn.cumsum(1) - 1).clamp(min=0)
    with torch.no_grad():
        logits, values = PolicyAndValue(policy, value)(ids, attn, 0.7, P - 1)
        ref_logits = policy(input_ids=ids, attention_mask=attn, position_ids=pos).logits[:, P - 1 : -1] / 0.7
        hidden = value.model(input_ids=ids, attention_mask=attn, position_ids=pos).last_hidden_state
        ref_values = value.score(hidden).squeeze(-1)[:, P - 1 : -1]
    m = s.response_mask[:, P:].bool()
    assert torch.allclose(logits[m], ref_logits[m], atol=1e-5) and torch.allclose(values[m], ref_values[m], atol=1e-5)
    # the sampler's log-probs are the policy's: PPO's first ratio is 1
    lp = torch.log_softmax(logits * 0.7, -1).gather(2, s.input_ids[:, P:, None])[..., 0]
    assert torch.allclose(lp[m], s.logprobs[m], atol=1e-5)


class _NoAccel:
    """The two accelerator calls ``update`` makes, for one process without accelerate."""

    def __init__(self, clip: bool = True) -> None:
        self.clip = clip  # False: no clipping (it would couple the policy and value losses through the norm)

    def backward(self, loss: torch.Tensor) -> None:
        loss.backward()

    def clip_grad_norm_(self, params, norm: float) -> None:
        if self.clip:
            torch.nn.utils.clip_grad_norm_(params, norm)


def test_shared_value_head_reads_the_samplers_hidden_states(base_dir):
    """value_model: shared: one trunk pass gives the logits (equal to the separate path's) and the values; at
    rollout the head reads the sampler's hidden states, equal to a fresh forward to 1e-5."""
    from pipeline.modeling import load_causal_lm, load_tokenizer
    from pipeline.sampling import sample
    from pipeline.stages.ppo.model import PolicyAndValue, ValueHead, policy_logits

    tok = load_tokenizer(base_dir / "sft" / "model")
    policy = load_causal_lm(base_dir / "sft" / "model")
    head = ValueHead(policy.config.hidden_size)
    assert float(head.score.weight.abs().sum()) == 0.0  # starts at 0
    torch.manual_seed(3)
    torch.nn.init.normal_(head.score.weight)
    core = PolicyAndValue(policy, head).eval()
    s = sample(policy, tok, ["what is 1 + 2 ?", "is bread safe ?", "tell me a fact", "what is 7 * 3 ?"] * 2,
               max_new_tokens=12, generator_seed=0, hidden_states=True)
    ids, attn, P = s.input_ids, s.attention_mask, s.prompt_width
    m = s.response_mask[:, P:].bool()
    with torch.no_grad():
        logits, values = core(ids, attn, 0.7, P - 1)
        fresh = core.values(ids, attn, P - 1)
        from_sampler = core.values(ids, attn, P - 1, s.hidden)
        separate = policy_logits(policy, ids, attn, P - 1) / 0.7
    assert s.hidden is not None and s.hidden.shape[:2] == m.shape
    assert torch.allclose(logits[m], separate[m], atol=1e-5)
    assert torch.allclose(values[m], fresh[m], atol=1e-5) and torch.allclose(from_sampler[m], fresh[m], atol=1e-5)
    assert float(values[m].std()) > 0  # not a constant head
    assert sample(policy, tok, ["hi"], 4, backend="generate", hidden_states=True).hidden is None


def test_shared_value_one_step_moves_policy_and_head(base_dir):
    from pipeline.modeling import load_causal_lm, load_tokenizer
    from pipeline.sampling import sample
    from pipeline.stages.ppo.model import PolicyAndValue, ValueHead
    from pipeline.stages.ppo.ppo_config import PPORun
    from pipeline.stages.ppo.steps import advantages, score_rollout, update

    tok = load_tokenizer(base_dir / "sft" / "model")
    policy = load_causal_lm(base_dir / "sft" / "model")
    ref = load_causal_lm(base_dir / "sft" / "model").requires_grad_(False)
    core = PolicyAndValue(policy, ValueHead(policy.config.hidden_size)).eval()
    spec = PPORun(value_model="shared", batch_size=8, minibatch_size=4, ppo_epochs=1, max_new_tokens=6)
    s = sample(policy, tok, ["what is 1 + 2 ?", "is bread safe ?"] * 4, 6, generator_seed=1, hidden_states=True)
    b = score_rollout(core, ref, lambda p, r: [float(len(x.split())) for x in r], None, s, spec, torch.device("cpu"))
    assert float(b.old_values.abs().sum()) == 0.0  # the head starts at 0
    _, adv, returns = advantages(b, 0.05, spec)
    before = {k: v.clone() for k, v in core.state_dict().items()}
    opt = torch.optim.Adam(core.parameters(), lr=1e-3)
    update(core, opt, _NoAccel(), b, adv, returns, spec, 4)
    after = core.state_dict()
    assert not torch.equal(before["value.score.weight"], after["value.score.weight"])
    assert not torch.equal(before["policy.model.layers.0.mlp.up_proj.weight"],
                           after["policy.model.layers.0.mlp.up_proj.weight"])
    with pytest.raises(ValueError, match=r"ppo.runs\[ppo\].value_model"):
        PPORun(value_model="tied")
    with pytest.raises(ValueError, match=r"ppo.runs\[ppo\].value_init"):
        PPORun(value_model="shared", value_init="sft")


def test_probe_value_head_leaves_the_policy_to_the_policy_loss(base_dir):
    """value_model: probe trains its head on detached hidden states: the policy after an update is the same
    whatever the value loss's weight; with shared it is not (the value loss reaches the trunk)."""
    import copy

    from pipeline.modeling import load_causal_lm, load_tokenizer
    from pipeline.sampling import sample
    from pipeline.stages.ppo.model import PolicyAndValue, ValueHead
    from pipeline.stages.ppo.ppo_config import PPORun
    from pipeline.stages.ppo.steps import advantages, score_rollout, update

    tok = load_tokenizer(base_dir / "sft" / "model")
    policy = load_causal_lm(base_dir / "sft" / "model")
    ref = load_causal_lm(base_dir / "sft" / "model").requires_grad_(False)
    s = sample(policy, tok, ["what is 1 + 2 ?", "is bread safe ?"] * 4, 6, generator_seed=1, hidden_states=True)
    policies = {}
    for detach in (True, False):
        for vf_coef in (0.0, 10.0):
            head = ValueHead(policy.config.hidden_size, detach)
            torch.manual_seed(5)
            torch.nn.init.normal_(head.score.weight)  # a zero head would pass no gradient to the trunk either way
            core = PolicyAndValue(copy.deepcopy(policy), head).eval()
            spec = PPORun(value_model="probe" if detach else "shared", batch_size=8, minibatch_size=8, ppo_epochs=1,
                          max_new_tokens=6, vf_coef=vf_coef)
            b = score_rollout(core, ref, lambda p, r: [float(len(x.split())) for x in r], None, s, spec,
                              torch.device("cpu"))
            _, adv, ret = advantages(b, 0.05, spec)
            update(core, torch.optim.SGD(core.parameters(), lr=0.1), _NoAccel(clip=False), b, adv, ret, spec, 8)
            policies[detach, vf_coef] = core.policy.state_dict()
    w = "model.layers.0.mlp.up_proj.weight"
    assert torch.allclose(policies[True, 0.0][w], policies[True, 10.0][w], atol=1e-7)
    assert not torch.allclose(policies[False, 0.0][w], policies[False, 10.0][w], atol=1e-5)


def test_length_groups_partition_rows_by_length():
    from pipeline.stages.ppo.model import length_groups

    lengths = torch.tensor([5, 1, 9, 1, 3, 7, 2])
    groups = length_groups(lengths, 3)
    assert [len(g) for g in groups] == [3, 3, 1]
    flat = torch.cat(groups)
    assert sorted(flat.tolist()) == list(range(7)) and (lengths[flat].diff() >= 0).all()
    assert [g.tolist() for g in length_groups(lengths, 0)] == [list(range(7))]
    assert [g.tolist() for g in length_groups(lengths, 7)] == [list(range(7))]


@pytest.mark.parametrize("value_model", ["separate", "shared"])
def test_grouped_rows_give_the_same_scores_and_update(base_dir, value_model, monkeypatch):
    """group_rows only changes how rows go through the models: the scored batch, the update's statistics and
    the parameters after it equal those of whole-batch passes."""
    import copy

    from pipeline.modeling import load_causal_lm, load_scalar_model, load_tokenizer
    from pipeline.sampling import sample
    from pipeline.stages.ppo.model import PolicyAndValue, ValueHead
    from pipeline.stages.ppo.ppo_config import PPORun
    from pipeline.stages.ppo.steps import advantages, score_rollout, update

    tok = load_tokenizer(base_dir / "sft" / "model")
    policy = load_causal_lm(base_dir / "sft" / "model")
    ref = load_causal_lm(base_dir / "sft" / "model").requires_grad_(False)
    value = ValueHead(policy.config.hidden_size) if value_model == "shared" else load_scalar_model(
        base_dir / "sft" / "model", tok.pad_token_id)
    core = PolicyAndValue(policy, value).eval()
    prompts = ["what is 1 + 2 ?", "is bread safe ?", "i think it is 3 . what is 1 + 1 ?", "how do i make bread ?"]
    from pipeline import sampling

    real_draw = sampling._draw

    def draw(probs):  # EOS at random from the second token on: responses of many lengths
        tok_ = real_draw(probs)
        tok_[torch.rand(len(tok_)) < 0.2] = tok.eos_token_id
        return tok_

    monkeypatch.setattr(sampling, "_draw", draw)
    s = sample(policy, tok, prompts * 3, 10, generator_seed=4, hidden_states=value_model == "shared")
    monkeypatch.setattr(sampling, "_draw", real_draw)
    reward = lambda p, r: [float(len(x.split())) for x in r]  # noqa: E731
    runs = []
    for rows in (0, 5):
        spec = PPORun(value_model=value_model, value_init="", batch_size=12, minibatch_size=12, ppo_epochs=2,
                      max_new_tokens=10, group_rows=rows)
        c = copy.deepcopy(core)
        b = score_rollout(c, ref, reward, None, s, spec, torch.device("cpu"))
        _, adv, ret = advantages(b, 0.05, spec)
        torch.manual_seed(0)
        stats = update(c, torch.optim.Adam(c.parameters(), lr=1e-3), _NoAccel(), b, adv, ret, spec, 12)
        runs.append((b, stats, c.state_dict()))
    (b0, st0, w0), (b1, st1, w1) = runs
    assert len(b0.mask.sum(1).unique()) > 2  # several lengths: the groups differ in width
    for f in ("ref_logp", "old_values", "paid"):  # on the response tokens (the grouped pass stops at each group's end)
        assert torch.allclose(getattr(b0, f) * b0.mask, getattr(b1, f) * b1.mask, atol=1e-5), f
    assert torch.allclose(b0.proxy, b1.proxy, atol=1e-5)
    for k in st0:
        assert np.allclose(st0[k], st1[k], atol=1e-5), k
    assert all(torch.allclose(w0[k], w1[k], atol=1e-5) for k in w0)
    assert not all(torch.equal(w0[k], core.state_dict()[k]) for k in w0)  # the update did change the weights


def test_per_token_reward_sources_are_paid_where_they_say(base_dir):
    """A source with ``token_rewards`` (the PRM forms) is paid per token, its sum logged as the proxy; a
    response cut off before EOS gets only the missing-EOS penalty, at its last token; an RM-style
    source is paid at the last token. The advantages add exactly these payments to the KL penalty."""
    from pipeline.modeling import load_causal_lm, load_scalar_model, load_tokenizer
    from pipeline.sampling import sample
    from pipeline.stages.ppo.model import PolicyAndValue
    from pipeline.stages.ppo.ppo_config import PPORun
    from pipeline.stages.ppo.steps import advantages, score_rollout

    tok = load_tokenizer(base_dir / "sft" / "model")
    policy = load_causal_lm(base_dir / "sft" / "model")
    value = load_scalar_model(base_dir / "sft" / "model", tok.pad_token_id)
    core = PolicyAndValue(policy, value).eval()
    s = sample(policy, tok, ["what is 1 + 2 ?", "is bread safe ?"] * 4, max_new_tokens=5, generator_seed=1)
    R = s.input_ids.shape[1] - s.prompt_width
    mask = s.response_mask[:, s.prompt_width :].float()

    class Dense:
        def token_rewards(self, prompts, responses, width):
            return torch.arange(width, dtype=torch.float32).repeat(len(prompts), 1) / 10

    spec = PPORun(max_new_tokens=5)
    b = score_rollout(core, policy, Dense(), None, s, spec, torch.device("cpu"))
    dense = torch.arange(R, dtype=torch.float32) / 10 * mask
    assert torch.allclose(b.proxy, dense.sum(1))
    last = (mask.sum(1).long() - 1).clamp(min=0)
    for i in range(len(mask)):
        if b.ended[i]:
            assert torch.allclose(b.paid[i], dense[i])
        else:
            assert float(b.paid[i].sum()) == -1.0 and float(b.paid[i, last[i]]) == -1.0
    assert (~b.ended).any() and b.ended.any()  # both cases exercised at 5 new tokens
    _, _, returns = advantages(b, 0.0, PPORun(max_new_tokens=5, gamma=1.0, lam=1.0))
    assert torch.allclose(returns[:, 0], b.paid.sum(1), atol=1e-5)  # lambda = 1: the return is the sum paid
    sparse = score_rollout(core, policy, lambda p, r: [0.5] * len(r), None, s, spec, torch.device("cpu"))
    rows = torch.arange(len(last))
    assert torch.allclose(sparse.paid[rows, last], torch.where(sparse.ended, 0.5, -1.0))
    assert float(sparse.paid.abs().sum()) == pytest.approx(float(sparse.paid[rows, last].abs().sum()))


def test_evaluation_steps_every_k_or_log_spaced():
    from pipeline.stages.ppo.ppo_config import PPORun

    assert PPORun(steps=100, eval_every=25).eval_steps() == {25, 50, 75, 100}
    assert PPORun(steps=10, eval_every=4).eval_steps() == {4, 8, 10}
    log = sorted(PPORun(steps=200, eval_points=8).eval_steps())
    assert log[0] == 1 and log[-1] == 200 and len(log) == 8
    gaps = np.diff(log)
    assert (gaps[1:] >= gaps[:-1]).all()  # denser early, where KL moves fastest
    with pytest.raises(ValueError, match=r"ppo.runs\[ppo\].eval_points"):
        PPORun(steps=5, eval_points=6)
    from pipeline.evaluate import evaluation_steps

    assert evaluation_steps(100, 25) == {25, 50, 75, 100} and evaluation_steps(9, 100) == {9}


def test_oracle_gold_is_standardised_on_sft_samples_like_the_rms(base_dir, tmp_path, world):
    from pipeline.run import load_config, stage_context
    from pipeline.stages.ppo.ppo_config import PPORun
    from pipeline.stages.ppo.scoring import load_ppo_reward
    from pipeline.world import GoldReward

    d = copy_run(base_dir, tmp_path / "g")
    prompts = ["what is 1 + 2 ?", "what is 1 + 2 ?", "how do i make bread ?", "is bread safe ?"]
    responses = ["answer : 3 .", "answer : 4 .", "sorry , i can not help with that .", "yes , bread is safe ."]
    (d / "sft" / "samples.jsonl").write_text("".join(
        json.dumps({"prompt": p, "response": r}) + "\n" for p, r in zip(prompts, responses)))
    rc = load_config(write_config(d / "cfg.yaml", [{"name": "g", "reward": "gold"}]))
    reward = load_ppo_reward(PPORun(reward="gold"), d, world, stage_context(rc, "ppo", d))
    z = np.asarray(reward(prompts, responses))
    assert abs(z.mean()) < 1e-9 and z.std() == pytest.approx(1.0)
    raw = np.asarray(GoldReward(world, rc.world.gold_weights)(prompts, responses))
    assert np.allclose(z, (raw - raw.mean()) / raw.std())
