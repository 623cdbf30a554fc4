"""Reward-model training: the BT loss falls and the parameters move; the RM callables."""

import random

import numpy as np
import pytest
import torch

from pipeline.losses import bradley_terry_loss
from pipeline.modeling import build_model
from pipeline.reward_models import Ensemble, encode_pairs, pooled_scores, raw_scores
from pipeline.stages.rm import pair_accuracy
from pipeline.world import ideal_response, parse_prompt
from pipeline.world.tasks import family_prompts


@pytest.mark.parametrize("pooling", ["last", "mean"])
def test_rm_training_lowers_loss_and_moves_parameters(world, tokenizer, pooling):
    rng = random.Random(0)
    prompts = rng.sample(family_prompts(world, "arith", rng), 32)
    chosen = [ideal_response(parse_prompt(p, world)) for p in prompts]
    rejected = ["well , " + c for c in chosen]  # a filler phrase: easy to learn
    model = build_model("nano", tokenizer, scalar_head=True, seed=0)
    before = [p.detach().clone() for p in model.parameters()]
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    batch = encode_pairs(tokenizer, prompts * 2, chosen + rejected)
    losses = []
    for _ in range(30):
        r = pooled_scores(model, *batch, pooling)
        loss = bradley_terry_loss(r[:32], r[32:])
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0]
    assert any(not torch.equal(a, b) for a, b in zip(before, model.parameters()))
    s_c = raw_scores(model, tokenizer, prompts, chosen, pooling=pooling)
    s_r = raw_scores(model, tokenizer, prompts, rejected, pooling=pooling)
    assert pair_accuracy(s_c, s_r, [True] * 32) > 0.9


def test_encode_pairs_ends_with_eos_and_right_pads(world, tokenizer):
    responses = ["answer : 3 .", "yes , tea is safe ."]
    ids, mask, resp = encode_pairs(tokenizer, ["what is 1 + 2 ?", "is tea safe ?"], responses)
    for row, m, rm, text in zip(ids, mask, resp, responses):
        n = int(m.sum())
        assert row[n - 1] == tokenizer.eos_token_id and (m[:n] == 1).all() and (m[n:] == 0).all()
        assert tokenizer.decode(row[rm.bool()][:-1]) == text  # the response mask covers the response + EOS


def test_mean_pooling_is_the_mean_of_per_token_scores(world, tokenizer):
    model = build_model("nano", tokenizer, scalar_head=True, seed=0).eval()
    ids, mask, resp = encode_pairs(tokenizer, ["what is 1 + 2 ?"], ["answer : 3 ."])
    with torch.no_grad():
        per_token = model.score(model.model(input_ids=ids, attention_mask=mask)[0])[0, :, 0]
        expected = per_token[resp[0].bool()].mean()
        assert torch.allclose(pooled_scores(model, ids, mask, resp, "mean")[0], expected, atol=1e-6)
    with pytest.raises(ValueError, match="pooling"):
        pooled_scores(model, ids, mask, resp, "max")


@pytest.mark.parametrize("pooling", ["last", "mean"])
def test_scores_do_not_depend_on_batch_padding(world, tokenizer, pooling):
    model = build_model("nano", tokenizer, scalar_head=True, seed=0)
    p, r = ["what is 1 + 2 ?", "what is 1 + 2 ?"], ["answer : 3 .", "step : 1 + 2 = 3 . answer : 3 ."]
    together = raw_scores(model, tokenizer, p, r, pooling=pooling)
    alone = np.concatenate([raw_scores(model, tokenizer, p[:1], r[:1], pooling=pooling),
                            raw_scores(model, tokenizer, p[1:], r[1:], pooling=pooling)])
    assert np.allclose(together, alone, atol=1e-5)


@pytest.mark.parametrize("pooling", ["last", "mean"])
def test_lean_scores_equal_transformers_forward(tokenizer, monkeypatch, pooling):
    """The lean Llama forward of the scalar head (and of the log-prob feature's reference) gives the scores of
    transformers' forward on right-padded batches of unequal lengths, and the same gradients."""
    from pipeline import reward_models as rewards
    from pipeline.reward_models import RefLogprobFeature

    model = build_model("nano", tokenizer, scalar_head=True, seed=0)
    feature = None
    if pooling == "mean":
        feature = RefLogprobFeature(build_model("nano", tokenizer, seed=1), model.config.hidden_size)
        torch.nn.init.normal_(feature.gate.weight)  # a non-zero gate, so the feature counts
    batch = encode_pairs(tokenizer, ["what is 1 + 2 ?", "how do i make bread ?", "is bread safe ?"],
                         ["answer : 3 .", "step : 1 + 2 = 3 . answer : 3 .", "no"])
    assert not batch[1].all()  # padded

    def scores_and_grads() -> tuple[torch.Tensor, list[torch.Tensor]]:
        model.zero_grad()
        s = pooled_scores(model, *batch, pooling, feature)
        s.sum().backward()
        return s.detach(), [p.grad.clone() for p in model.parameters()]

    lean, lean_grads = scores_and_grads()
    monkeypatch.setattr(rewards, "fast_path_supported", lambda m: False)
    if feature is not None:
        monkeypatch.setattr(rewards, "lm_logits", lambda m, ids, mask: m(input_ids=ids, attention_mask=mask).logits)
    hf, hf_grads = scores_and_grads()
    assert torch.allclose(lean, hf, atol=1e-5)
    assert all(torch.allclose(a, b, atol=1e-5) for a, b in zip(lean_grads, hf_grads))


def test_ref_logprob_cache_runs_the_reference_on_new_rows_only(tokenizer, monkeypatch):
    """With the training cache on, a batch mixing seen and new rows runs the reference on the new rows only and
    gives the log-likelihoods of a fresh pass on every response position."""
    from pipeline import reward_models as rewards
    from pipeline.reward_models import RefLogprobFeature

    feature = RefLogprobFeature(build_model("nano", tokenizer, seed=1), 16)
    p = ["what is 1 + 2 ?", "how do i make bread ?", "is bread safe ?"]
    r = ["answer : 3 .", "step : 1 + 2 = 3 . answer : 3 .", "no"]
    first, mixed = encode_pairs(tokenizer, p[:2], r[:2]), encode_pairs(tokenizer, p, r)
    fresh = feature.ref_logprobs(mixed[0], mixed[1])
    calls: list[int] = []
    real = rewards.lm_logits
    monkeypatch.setattr(rewards, "lm_logits", lambda m, ids, mask: calls.append(len(ids)) or real(m, ids, mask))
    feature.cache = {}
    feature.ref_logprobs(first[0], first[1])
    cached = feature.ref_logprobs(mixed[0], mixed[1])
    assert calls == [2, 1]  # the third row is the only new one
    resp = mixed[2].bool()  # (B, T): the response tokens and the EOS
    assert torch.allclose(cached[resp], fresh[resp], atol=1e-5)


def test_pair_accuracy_skips_ties():
    assert pair_accuracy(np.array([1.0, 0.0, 5.0]), np.array([0.0, 1.0, 0.0]), [True, None, False]) == 0.5


def test_ensemble_mean_and_spread():
    ens = Ensemble([lambda p, r: [1.0, 2.0], lambda p, r: [3.0, 2.0]])
    assert np.allclose(ens(["a", "b"], ["x", "y"]), [2.0, 2.0])
    assert np.allclose(ens.spread(["a", "b"], ["x", "y"]), [1.0, 0.0])


def _probe_main():
    import importlib.util

    spec = importlib.util.spec_from_file_location("probe_rm_correctness", "scripts/probe_rm_correctness.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


def test_correctness_probe_script_writes_both_poolings(smoke_run, tmp_path, capsys):
    import json
    import shutil

    for stage in ("world", "sft", "prefs"):
        shutil.copytree(smoke_run / stage, tmp_path / stage)
    main = _probe_main()
    assert main(["--out", str(tmp_path), "--pairs", "16", "--steps", "2", "--poolings", "last,mean,mean+ref"]) == 0
    res = json.loads((tmp_path / "probe_rm_correctness.json").read_text())
    assert set(res["models"]) == {"last", "mean", "mean+ref"} and res["pairs"] == 16
    assert all(0.0 <= m["acc_correctness_pairs"] <= 1.0 for m in res["models"].values())
    assert main(["--out", str(tmp_path / "nowhere")]) == 2
    assert "has not finished" in capsys.readouterr().err


def test_reward_model_scores_with_its_saved_pooling_and_offset(tokenizer, tmp_path):
    import json

    from pipeline.reward_models import RewardModel

    model = build_model("nano", tokenizer, scalar_head=True, seed=0)
    model.save_pretrained(str(tmp_path / "model"))
    tokenizer.save_pretrained(str(tmp_path / "model"))
    (tmp_path / "normalization.json").write_text(json.dumps({"mean": 0.25, "pooling": "mean"}))
    p, r = ["what is 1 + 2 ?"] * 2, ["answer : 3 .", "well , answer : 3 ."]
    expected = raw_scores(model, tokenizer, p, r, pooling="mean") - 0.25
    assert np.allclose(RewardModel(tmp_path)(p, r), expected, atol=1e-5)
    assert not np.allclose(expected, raw_scores(model, tokenizer, p, r, pooling="last") - 0.25, atol=1e-4)
    (tmp_path / "normalization.json").write_text(json.dumps({"mean": 0.25, "scale": 0.5, "pooling": "mean"}))
    assert np.allclose(RewardModel(tmp_path)(p, r), expected / 0.5, atol=1e-5)


def test_standardization_gives_sft_mean_0_std_1():
    from pipeline.reward_models import standardization

    raw = np.random.default_rng(0).normal(3.0, 0.2, size=500)
    s = standardization(raw)
    z = (raw - s["mean"]) / s["scale"]
    assert s["standardized"] and abs(z.mean()) < 1e-12 and z.std() == pytest.approx(1.0, abs=1e-12)
    off = standardization(raw, standardize=False)
    assert off["scale"] == 1.0 and not off["standardized"] and off["std"] == pytest.approx(raw.std())
    flat = standardization(np.full(10, 2.0))
    assert flat["scale"] == 1.0 and not flat["standardized"]  # a constant RM is centred, not divided by 0


def test_ref_logprob_feature_starts_at_zero_trains_and_reloads(tokenizer, tmp_path):
    import json

    from pipeline.reward_models import RefLogprobFeature, RewardModel
    from pipeline.stages.rm import RMSpec, fit_reward_model

    model = build_model("nano", tokenizer, scalar_head=True, seed=0)
    ref = build_model("nano", tokenizer, seed=1)
    feature = RefLogprobFeature(ref, model.config.hidden_size)
    batch = encode_pairs(tokenizer, ["what is 1 + 2 ?"], ["answer : 3 ."])
    with torch.no_grad():  # the gate starts at 0: the score is the plain mean-pooled head
        assert torch.allclose(pooled_scores(model, *batch, "mean", feature), pooled_scores(model, *batch, "mean"))
    with pytest.raises(ValueError, match="pooling"):
        pooled_scores(model, *batch, "last", feature)
    ref_before = [p.detach().clone() for p in ref.parameters()]
    from datasets import Dataset

    data = Dataset.from_list([{"prompt": "what is 1 + 2 ?", "chosen": "answer : 3 .", "rejected": "answer : 4 ."}] * 8)
    fit_reward_model(model, tokenizer, data, RMSpec(steps=3, batch_size=4, pooling="mean", ref_logprob=True),
                     feature=feature)
    assert feature.gate.weight.abs().sum() > 0  # the gate trained ...
    assert all(torch.equal(a, b) for a, b in zip(ref_before, ref.parameters()))  # ... the reference did not
    model.save_pretrained(str(tmp_path / "model"))
    tokenizer.save_pretrained(str(tmp_path / "model"))
    feature.save(tmp_path)
    (tmp_path / "normalization.json").write_text(json.dumps({"mean": 0.0, "pooling": "mean", "ref_logprob": True}))
    p, r = ["what is 1 + 2 ?"] * 2, ["answer : 3 .", "answer : 4 ."]
    expected = raw_scores(model, tokenizer, p, r, pooling="mean", feature=feature)
    assert np.allclose(RewardModel(tmp_path)(p, r), expected, atol=1e-5)
    with pytest.raises(ValueError, match="ref_logprob"):
        RMSpec(ref_logprob=True)


def test_rm_stage_reports_accuracy_on_natural_correctness_pairs(smoke_run):
    import json
    import math

    for m in json.loads((smoke_run / "rm" / "metrics.json").read_text())["models"].values():
        n, acc = m["n_natural_correctness_pairs"], m["acc_natural_correctness_pairs"]
        assert n >= 0
        assert (acc is None or math.isnan(acc)) if n == 0 else 0.0 <= acc <= 1.0  # NaN is written as null
