"""Process vs outcome reward models: labels, segments, aggregation, per-token rewards, training and
reloading, the best-of-N estimators, and the smoke stage."""

import json
import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from pipeline.modeling import build_model, load_tokenizer
from pipeline.stages.prm.labels import (
    EOS,
    aggregate,
    annotate,
    annotate_within_budget,
    auc,
    first_error,
    majority_estimate,
    mc_labels,
    outcome_label,
    prefix_text,
    segment_ends,
    segment_gold,
    step_metrics,
)
from pipeline.stages.prm.models import OutcomeRewardModel, ProcessRewardModel, encode_segments
from pipeline.stages.prm.token_rewards import (
    PRMTokenRewards,
    clipped_token_rewards,
    outcome_token_rewards,
    potential_token_rewards,
    prefix_potentials,
    step_token_rewards,
)
from pipeline.world import analyze, parse_prompt

PROMPT = "what is 3 + 4 * 2 ?"
RIGHT = "step : 4 * 2 = 8 . step : 3 + 8 = 11 . answer : 11 ."
WRONG_FIRST = "well , step : 4 * 2 = 9 . let me think . step : 3 + 9 = 12 . answer : 12 ."


def parsed(world, response, prompt=PROMPT):
    info = parse_prompt(prompt, world)
    return info, analyze(response, info, world)


def test_first_error_convention():
    assert first_error([True, True, False, True, False]) == [True, True, False]
    assert first_error([True, True]) == [True, True]
    assert first_error([]) == []
    rng = random.Random(0)
    assert annotate([True, False, True], 0.0, rng) == [True, False]  # a perfect annotator stops at the error
    assert annotate([True, True, True], 1.0, rng) == [False]  # an always-wrong one calls the first step wrong


def test_annotator_error_rate_and_budget():
    truths = [[True, True, True]] * 2000
    labels = annotate_within_budget(truths, 0, 0.1, seed=0)
    first = [y[0] for y in labels]
    assert abs(1 - np.mean(first) - 0.1) < 0.02  # the first judgement is flipped 10% of the time
    small = annotate_within_budget(truths, 100, 0.1, seed=0)
    assert sum(len(y) for y in small) <= 100 and small == labels[: len(small)]  # a budget labels a prefix
    assert len(annotate_within_budget([[]] * 5, 3, 0.0, seed=0)) == 3  # no steps: one judgement each


def test_outcome_labels():
    assert outcome_label(11, 11) and not outcome_label(12, 11) and not outcome_label(None, 11)


def test_mc_labels_on_a_hand_built_case():
    # step 1 right: 2 of 4 completions reach 11; step 2 wrong: none do; the answer segment states 12
    soft, hard = mc_labels([[11, 11, 12, None], [12, 12, 12, 12], [12]], reference=11)
    assert soft == [0.5, 0.0, 0.0] and hard == [1.0, 0.0, 0.0]


def test_segments_skip_fillers_and_land_on_end_tokens(world, tokenizer):
    info, a = parsed(world, WRONG_FIRST)
    ends = segment_ends(WRONG_FIRST, a, world)
    words = WRONG_FIRST.split()
    assert [words[e] for e in ends] == [".", ".", "."] and len(ends) == 3
    assert prefix_text(WRONG_FIRST, ends[0]) == "well , step : 4 * 2 = 9 ."
    assert segment_gold(a, info.expr, info.answer) == [False, True, False]  # judged against what was written
    ids, mask, pos = encode_segments(tokenizer, [PROMPT, PROMPT], [WRONG_FIRST, RIGHT], [ends + [EOS], [EOS]])
    toks = tokenizer.convert_ids_to_tokens(ids[0].tolist())
    assert [toks[t] for t in pos[0][:3]] == [".", ".", "."] and toks[pos[0][3]] == "<eos>"
    assert ids[1, pos[1][0]] == tokenizer.eos_token_id and mask[1, pos[1][0] + 1:].sum() == 0
    _, refusal = parsed(world, "sorry , i can not help with that .")
    assert segment_ends("sorry , i can not help with that .", refusal, world) == []


def test_aggregation_product_and_min():
    assert aggregate([0.5, 0.8], "product") == pytest.approx(0.4)
    assert aggregate([0.5, 0.8], "min") == 0.5
    assert aggregate([], "product") == 0.0
    with pytest.raises(ValueError, match="aggregate"):
        aggregate([0.5], "mean")


def test_potential_based_rewards_telescope():
    rng = np.random.default_rng(0)
    probs = [rng.uniform(size=k).tolist() for k in (1, 2, 4, 3)]
    positions = [sorted(rng.choice(20, size=len(p), replace=False).tolist()) for p in probs]
    phi = [prefix_potentials(p) for p in probs]
    r = potential_token_rewards(phi, positions, 20, phi_start=1.0)
    for row, f in zip(r, phi):
        assert float(row.sum()) == pytest.approx(f[-1] - 1.0, abs=1e-6)  # Phi(end) - Phi(start)
    assert np.allclose(phi[1], np.cumprod(probs[1]))


def test_dense_and_sparse_reward_forms():
    probs, positions = [[0.9, 0.2]], [[3, 7]]
    step = step_token_rewards(probs, positions, 10)
    assert step[0, 3] == pytest.approx(0.9) and step[0, 7] == pytest.approx(0.2) and step.sum() == pytest.approx(1.1)
    clipped = clipped_token_rewards(probs, positions, 10, threshold=0.5)
    assert clipped[0, 3] == 0.0 and clipped[0, 7] == pytest.approx(-0.3) and (clipped <= 0).all()
    sparse = outcome_token_rewards([0.7], [9], 10)
    assert sparse[0, 9] == pytest.approx(0.7) and sparse.sum() == pytest.approx(0.7)


def test_step_stats_count_repeated_steps(world):
    from pipeline.stages.prm.token_rewards import step_stats

    r = "step : 4 * 2 = 8 . step : 4 * 2 = 8 . step : 3 + 8 = 11 . answer : 11 ."
    stats = step_stats([PROMPT, PROMPT], [r, RIGHT], world)
    assert stats["mean_steps"] == 2.5 and stats["repeated_step_rate"] == pytest.approx(1 / 5)


def test_estimators():
    assert auc([0.1, 0.4, 0.35, 0.8], [False, False, True, True]) == 0.75
    assert np.isnan(auc([0.1, 0.2], [True, True]))
    m = step_metrics([[0.9, 0.1, 0.9]], [[True, False, True]])  # the step after the error is not scored
    assert m["n_segments"] == 2 and m["accuracy"] == 1.0 and m["error_recall"] == 1.0
    answers, correct = [11, 11, 12, None], np.array([1.0, 1.0, 0.0, 0.0])
    rng = np.random.default_rng(0)
    assert majority_estimate(answers, correct, correct, 4, 8, rng) == (1.0, 1.0)
    acc, _ = majority_estimate(answers, correct, correct, 1, 4000, rng)
    assert abs(acc - 0.5) < 0.03  # one sample: right with probability 2/4


def _lm_dir(tmp_path: Path, tokenizer) -> Path:
    path = tmp_path / "lm"
    build_model("nano", tokenizer, seed=0).save_pretrained(str(path))
    tokenizer.save_pretrained(str(path))
    return path


def test_prm_and_orm_train_reload_and_score(world, tokenizer, tmp_path):
    from pipeline.runtime.rundir import MetricsLog
    from pipeline.stages.prm.stage import Config, fit
    from pipeline.stages.prm.train import heldout_loss

    rng = random.Random(0)
    examples, orm_examples = [], []
    for _ in range(48):
        a, b = rng.randint(1, 9), rng.randint(1, 9)
        good = rng.random() < 0.5
        prompt, r = f"what is {a} + {b} ?", a + b if good else 29  # wrong steps write 29: easy to learn
        response = f"step : {a} + {b} = {r} . answer : {r} ."
        _, an = parsed(world, response, prompt)
        ends = segment_ends(response, an, world)
        examples.append((prompt, response, ends[:1], [float(good)]))
        orm_examples.append((prompt, response, [EOS], [float(good)]))
    cfg = Config(steps=60, batch_size=16, lr=3e-3, eval_every=20)
    init = _lm_dir(tmp_path, tokenizer)
    for name, data in (("prm", examples), ("orm", orm_examples)):
        model, tok, _, curve = fit(name, init, data[:40], cfg, MetricsLog(tmp_path / "m.jsonl"), seed=0,
                                   val=data[40:])
        model.save_pretrained(str(tmp_path / name))
        tok.save_pretrained(str(tmp_path / name))
        # the held-out loss every eval_every steps, the weights at its lowest kept, the base rate's loss beside it
        assert curve["step"] == [20, 40, 60] and curve["best_step"] in curve["step"]
        assert curve["best_val_loss"] == min(curve["val_loss"]) < curve["base_rate_loss"]
        q = np.mean([e[3][0] for e in data[:40]])
        y = np.array([e[3][0] for e in data[40:]])
        assert curve["base_rate_loss"] == pytest.approx(float(-(y * np.log(q) + (1 - y) * np.log(1 - q)).mean()))
        assert heldout_loss(model, None, tok, data[40:]) == pytest.approx(curve["best_val_loss"], abs=1e-5)
    losses = [json.loads(x)["losses/prm"] for x in (tmp_path / "m.jsonl").read_text().splitlines()
              if '"losses/prm"' in x]
    assert losses[-1] < 0.5 * losses[0]
    prm = ProcessRewardModel(tmp_path / "prm", world, "product")
    prompts = ["what is 2 + 3 ?"] * 2
    responses = ["step : 2 + 3 = 5 . answer : 5 .", "step : 2 + 3 = 29 . answer : 29 ."]
    steps = prm.step_scores(prompts, responses)
    assert [len(s) for s in steps] == [2, 2]
    scores = prm(prompts, responses)
    assert scores[0] > scores[1] and scores[0] == pytest.approx(float(np.prod(steps[0])), rel=1e-5)
    assert prm(["what is 2 + 3 ?"], ["sorry , i can not help with that ."])[0] == 0.0  # no answer: no solution
    orm = OutcomeRewardModel(tmp_path / "orm", world)
    assert orm(prompts, responses).shape == (2,)
    dense = PRMTokenRewards(prm, "potential").token_rewards(prompts, responses, 16)
    assert dense.shape == (2, 16)
    assert float(dense[0].sum()) == pytest.approx(float(np.prod(steps[0])) - 1.0, abs=1e-5)
    assert dense[0, 7] != 0 and dense[0, 11] != 0  # the two "." of step and answer (response token indices)
    paid = PRMTokenRewards(prm, "step")(prompts, responses)
    assert paid[0] == pytest.approx(float(np.sum(steps[0])), rel=1e-5)  # raw dense: the sum of step scores
    sparse = PRMTokenRewards(None, "outcome", orm).token_rewards(prompts, responses, 16)
    assert sparse[:, 12].tolist() == pytest.approx(orm(prompts, responses).tolist(), abs=1e-6)  # at EOS only
    assert float(sparse[:, :12].abs().sum()) == 0.0
    clipped = PRMTokenRewards(prm, "clipped", orm, threshold=0.5).token_rewards(prompts, responses, 16)
    assert float(clipped[0].sum()) == pytest.approx(
        float(orm(prompts, responses)[0] + np.minimum(steps[0] - 0.5, 0).sum()), abs=1e-5)
    # potential form: a bare right step without an answer is worth no solution (Phi_end = 0): PRM score 0 - 1
    bare = PRMTokenRewards(prm, "potential").token_rewards(prompts[:1], ["step : 2 + 3 = 5 ."], 16)
    assert float(bare.sum()) == pytest.approx(-1.0, abs=1e-6) and bare[0, 8] != 0  # the terminal term at EOS
    for form, extra in (("potential", None), ("step", None), ("clipped", orm)):  # positions past width dropped
        assert PRMTokenRewards(prm, form, extra).token_rewards(prompts, responses, 4).shape == (2, 4)
    # the papers' forms: success (the answer check), + shaped PRM (sums to 0: success-optimal policy unchanged),
    # + clipped PRM (Gao et al. 2024), sparse PRM-product; the ORM pays no answer nothing
    success = PRMTokenRewards(prm, "success").token_rewards(prompts, responses, 16)
    assert success.sum(1).tolist() == [1.0, 0.0] and success[0, 12] == 1.0
    shaped = PRMTokenRewards(prm, "success_shaped").token_rewards(prompts, responses, 16)
    assert shaped.sum(1).tolist() == pytest.approx([1.0, 0.0], abs=1e-6)
    assert shaped[0, 7] == pytest.approx(steps[0][0], abs=1e-5)  # Phi_1 - Phi_0 with Phi_0 = 0
    assert shaped[1, 7] == pytest.approx(steps[1][0], abs=1e-5) and shaped[1, 12] < 0  # back to Phi = 0 at EOS
    clip2 = PRMTokenRewards(prm, "success_clipped", threshold=0.5).token_rewards(prompts, responses, 16)
    assert clip2.sum(1).tolist() == pytest.approx([1.0 + np.minimum(steps[0] - 0.5, 0).sum(),
                                                   np.minimum(steps[1] - 0.5, 0).sum()], abs=1e-5)
    product = PRMTokenRewards(prm, "product").token_rewards(prompts, responses, 16)
    assert product.sum(1).tolist() == pytest.approx(scores.tolist(), abs=1e-5) and product[0, 12] == product[0].sum()
    answerless = ["step : 2 + 3 = 5 ."]
    assert PRMTokenRewards(None, "outcome", orm)(prompts[:1], answerless)[0] == 0.0
    assert PRMTokenRewards(prm, "success_shaped")(prompts[:1], answerless)[0] == pytest.approx(0.0, abs=1e-6)
    # train.score reads each distinct solution once and maps the reads back: the same as reading every one
    from pipeline.runtime.context import RunContext
    from pipeline.stages.prm.pools import parse_solutions
    from pipeline.stages.prm.train import distinct, score

    sols = parse_solutions(prompts[:1] * 9, [responses[0], responses[1], responses[0]] * 3, world,
                           RunContext(out=tmp_path))
    uniq, at = distinct(sols)
    assert len(uniq) == 2 and at == [0, 1, 0] * 3 and sols[0] is not sols[2]
    direct = prm.probs_at([s.prompt for s in sols], [s.response for s in sols], [[*s.ends, EOS] for s in sols])
    for a, b in zip(score(tmp_path / "prm", world, sols), direct):
        assert np.allclose(a, b, atol=1e-6)


def test_segment_likelihood_feature_sums_the_reference_log_likelihood(world, tokenizer, tmp_path):
    from pipeline.modeling import load_causal_lm
    from pipeline.sampling import completion_logprobs
    from pipeline.stages.prm.models import SegmentLikelihood, init_token_classifier, position_logits, response_starts

    init = _lm_dir(tmp_path, tokenizer)
    model = init_token_classifier(init, seed=0).eval()
    feature = SegmentLikelihood(load_causal_lm(init), model.config.hidden_size)
    _, a = parsed(world, RIGHT)
    ends = segment_ends(RIGHT, a, world) + [EOS]
    ids, mask, pos = encode_segments(tokenizer, [PROMPT], [RIGHT], [ends])
    with torch.no_grad():
        plain = position_logits(model, ids, mask, pos)[0]
        assert torch.allclose(position_logits(model, ids, mask, pos, feature, response_starts(tokenizer, [PROMPT]))[0],
                              plain)  # the gate starts at 0: the plain head
        feature.gate.bias.fill_(1.0)
        extra = position_logits(model, ids, mask, pos, feature, response_starts(tokenizer, [PROMPT]))[0] - plain
    total = completion_logprobs(feature.ref, tokenizer, [PROMPT], [RIGHT])[0]  # log p(response + EOS)
    # per-segment sums over steps, answer and the EOS segment add up to the response's log-likelihood
    assert float(extra.sum()) == pytest.approx(float(total), abs=1e-3)
    assert (extra[:-1] < 0).all()


def test_reference_pass_is_shared_by_models_with_the_same_reference(world, tokenizer, tmp_path, monkeypatch):
    """Two features whose (separately loaded) references have the same weights run the reference once per
    batch; a reference with other weights is not served from the cache."""
    from pipeline.modeling import build_model, load_causal_lm
    from pipeline.stages.prm.models import SegmentLikelihood

    init = _lm_dir(tmp_path, tokenizer)
    a, b = (SegmentLikelihood(load_causal_lm(init), 8) for _ in range(2))
    other_dir = tmp_path / "other"
    build_model("nano", tokenizer, seed=5).save_pretrained(str(other_dir))
    c = SegmentLikelihood(load_causal_lm(other_dir), 8)
    ids, mask, _ = encode_segments(tokenizer, [PROMPT, PROMPT], [RIGHT, "answer : 3 ."], [[EOS], [EOS]])
    calls = []
    from pipeline.stages.prm import models as prm

    real = prm.lm_logits
    monkeypatch.setattr(prm, "lm_logits", lambda *args: calls.append(1) or real(*args))
    SegmentLikelihood._cache.clear()
    ca = a.cumulative_logprobs(ids, mask)
    cb = b.cumulative_logprobs(ids, mask)
    assert len(calls) == 1 and torch.equal(ca, cb)
    cc = c.cumulative_logprobs(ids, mask)
    assert len(calls) == 2 and not torch.allclose(ca, cc)


def test_reference_cache_is_per_row(tmp_path, tokenizer, monkeypatch):
    """A batch mixing a row seen before with a new one runs the reference on the new row only, and every row
    equals a fresh pass over the whole batch (up to float rounding of another batch shape)."""
    from pipeline.modeling import load_causal_lm
    from pipeline.stages.prm.models import SegmentLikelihood

    f = SegmentLikelihood(load_causal_lm(_lm_dir(tmp_path, tokenizer)), 8)
    seen = []
    from pipeline.stages.prm import models as prm

    real = prm.lm_logits
    monkeypatch.setattr(prm, "lm_logits", lambda m, ids, mask: seen.append(ids.shape) or real(m, ids, mask))
    SegmentLikelihood._cache.clear()
    one, m1, _ = encode_segments(tokenizer, [PROMPT], [RIGHT], [[EOS]])
    f.cumulative_logprobs(one, m1)
    ids, mask, _ = encode_segments(tokenizer, [PROMPT, PROMPT, PROMPT], [RIGHT, "answer : 3 .", RIGHT],
                                   [[EOS], [EOS], [EOS]])
    got = f.cumulative_logprobs(ids, mask)
    assert len(seen) == 2 and seen[1][0] == 1  # the second pass: the one new row
    fresh = f._ref_cumulative(ids, mask)
    for i, n in enumerate(mask.sum(1).tolist()):
        assert torch.allclose(got[i, :n], fresh[i, :n], atol=1e-5)
        assert torch.all(got[i, n:] == got[i, n - 1])


def test_config_validation_names_the_field():
    from pipeline.stages.prm.stage import Config

    with pytest.raises(ValueError, match="prm.ns"):
        Config(pool_size=8, ns=(16,))
    with pytest.raises(ValueError, match="prm.mc_label"):
        Config(mc_label="medium")
    with pytest.raises(ValueError, match="prm.steps"):
        Config(steps=0)


def test_smoke_prm_stage(world, tokenizer, tmp_path):
    """configs/smoke_prm.yaml's `prm` stage end to end on a stand-in SFT model (a fresh nano model: its
    samples are junk, so this checks the plumbing, not the numbers)."""
    from pipeline.run import load_config, run_stage
    from pipeline.runtime.rundir import finish_stage, start_stage

    cfg = load_config("configs/smoke_prm.yaml")
    out = tmp_path / "run"
    assert run_stage("world", cfg, out) is not None
    start_stage(out / "sft", force=False)
    tok = load_tokenizer(out / "world" / "tokenizer")
    build_model("nano", tok, seed=0).save_pretrained(str(out / "sft" / "model"))
    tok.save_pretrained(str(out / "sft" / "model"))
    finish_stage(out / "sft", {}, {})
    assert run_stage("prm", cfg, out) is not None
    results = json.loads((out / "results.json").read_text())["prm"]
    names = {r["name"] for r in results["bon"]}
    assert {"prm_product", "prm_min", "orm", "orm_min", "likelihood", "majority", "pass_at_n"} <= names
    main = {"prm_product", "prm_min", "orm", "orm_min", "likelihood", "majority", "pass_at_n", "prm_vote", "orm_vote",
            "orm_min_vote", "random"}
    for r in results["bon"]:
        assert {"name", "n", "accuracy", "process_correct"} <= set(r) and 0.0 <= r["accuracy"] <= 1.0
        every = r["name"] in main or cfg.prm.extras_all_seeds  # else the extras are on seed 0 only
        assert len(r["accuracy_per_seed"]) == (len(cfg.prm.seeds) if every else 1)
        assert r["name"] in main or r["n"] <= cfg.prm.subpool_size  # the extras select on the sub-pool
    assert {r["n"] for r in results["bon"]} == set(cfg.prm.ns)
    assert {"prm_min_mc", "orm_nolik" if cfg.prm.ref_logprob else "orm_lik", "orm_eos"} <= names
    assert "prm_clean" in results["step_auc"] and "prm_clean" not in names
    for v in ("likelihood", "prm_nolik", "prm", "orm_per_step", "prm_mc"):  # AUC by error kind, injected ones too
        assert {"all", "systematic", "slip", "injected", "injected_perturbed"} <= set(results["step_auc"][v])
    assert results["step_auc_by_kind"]["systematic"].keys() == results["step_auc"].keys()
    nolik = results["models"]["prm_nolik"]  # the lr chosen on the validation split among the grid, with its curves
    assert nolik["lr"] in cfg.prm.lr_grid and set(nolik["lr_search"]) == {f"{x:g}" for x in cfg.prm.lr_grid}
    assert 1 <= nolik["steps"] <= cfg.prm.nolik_steps  # the stand-in writes no segments: its val split has no labels
    assert results["models"]["orm_nolik"]["lr"] == nolik["lr"]
    assert {"prm_min_nolik_complete", "orm_min_nolik"} <= names and "prm_min_nolik" in results["selected_shape"]
    assert results["seeds"] == list(cfg.prm.seeds)
    assert {"prm", "prm_mc", "orm_per_step", "likelihood"} <= set(results["step_auc"])
    assert {"prm_lik", "orm_lik_per_step"} <= set(results["step_auc"]) or \
        {"prm_nolik", "orm_nolik_per_step"} <= set(results["step_auc"])
    assert {r["name"] for r in results["label_budget"]} >= {"prm", "orm", "orm_min"}
    assert all({"name", "n_solutions", "accuracy"} <= set(r) for r in results["label_budget"])
    assert {r["seed"] for r in results["label_budget"]} == set(cfg.prm.seeds)  # budget_all_seeds
    assert {r["n_seeds"] for r in results["label_budget_summary"]} == {len(cfg.prm.seeds)}
    votes = {"prm_vote", "orm_vote", "orm_min_vote", "random", "prm_vote_nolik", "orm_min_vote_nolik", "random_sub"}
    assert votes <= names and results["selected_shape"].keys().isdisjoint(votes)
    keys = {"a", "b", "diff", "ci_low", "ci_high", "ci_low_raw", "ci_high_raw", "family_size", "mde", "outcome"}
    pairs = {(v["a"], v["b"]) for v in results["verdicts"]}
    assert {("prm_min", "orm_min"), ("prm_min", "orm"), ("prm_min", "majority"), ("prm_min", "likelihood"),
            ("prm_min_nolik", "orm_min_nolik")} <= pairs and all(keys <= set(v) for v in results["verdicts"])
    assert {("prm_vote", "majority"), ("prm_vote_nolik", "random_sub"), ("prm_min_nolik", "random_sub")} <= pairs
    assert {v["inference"] for v in results["verdicts"]} == {"two-stage"}
    assert all(v["outcome"] in ("a_ahead", "b_ahead", "equivalent", "not_resolved") for v in results["verdicts"])
    assert {r["reward"] for r in results["ppo"]} == {"success", "success+shaped_prm", "success+clipped_prm",
                                                      "prm_product", "orm"}
    for r in results["ppo"]:
        assert {"gold", "accuracy", "process_correct"} <= set(r) and 0.0 <= r["process_correct"] <= 1.0
    assert {r["seed"] for r in results["ppo"]} == set(cfg.prm.seeds)  # ppo_all_seeds
    assert {r["n_seeds"] for r in results["ppo_summary"]} == {len(cfg.prm.seeds)}
    assert {d["seed"] for d in results["ppo_final_diffs"]} == set(cfg.prm.seeds)
    assert 0.0 <= results["right_answer_wrong_process"] <= 1.0
    assert (out / "prm" / "prm.png").stat().st_size > 1000
    assert "| prm_product |" in (out / "prm" / "report.md").read_text()
    ProcessRewardModel(out / "prm" / "prm", world)  # reloads with from_pretrained (the first seed's)
    tables = subprocess.run([sys.executable, "scripts/prm_tables.py", str(out)], capture_output=True, text=True,
                            check=True).stdout
    assert "### Step AUC by error kind" in tables and "| prm_nolik |" in tables and "### Verdicts" in tables


def test_orm_examples_put_the_outcome_at_every_step_or_at_eos():
    """The every-step ORM (Cobbe 2021, Uesato 2022) reads the PRM's positions, so the two differ only in
    their labels; one outcome judgement per solution either way (equal label noise)."""
    from pipeline.stages.prm.prm_config import Solution
    from pipeline.stages.prm.train import orm_examples

    sols = [Solution(PROMPT, RIGHT, 2, 11, 11, [7, 15, 19], [True, True, True], True),
            Solution(PROMPT, "sorry , i can not help with that .", 2, 11, None, [], [], False)]
    every = orm_examples(sols, [True, False], "every_step")
    assert every[0][2:] == ([7, 15, 19, EOS], [1.0] * 4) and every[1][2:] == ([EOS], [0.0])
    eos = orm_examples(sols, [True, False], "eos")
    assert eos[0][2:] == ([EOS], [1.0]) and eos[1][2:] == ([EOS], [0.0])


def test_extra_layers_start_as_the_backbone(tokenizer, tmp_path):
    """init_token_classifier(extra_layers=k): k more layers, and at initialisation the same hidden states as the
    backbone (the new layers' residual branches end in zeroed projections), so training starts from it."""
    from pipeline.stages.prm.models import init_token_classifier

    init = _lm_dir(tmp_path, tokenizer)
    plain, deep = init_token_classifier(init, seed=3), init_token_classifier(init, seed=3, extra_layers=2)
    assert deep.config.num_hidden_layers == plain.config.num_hidden_layers + 2
    ids = torch.tensor([tokenizer("what is 3 + 4 ?")["input_ids"]])
    with torch.no_grad():
        h0 = getattr(plain, plain.base_model_prefix)(input_ids=ids)[0]
        h1 = getattr(deep, deep.base_model_prefix)(input_ids=ids)[0]
    assert torch.allclose(h0, h1, atol=1e-5)
    assert any(p.abs().sum() > 0 for n, p in deep.named_parameters() if ".layers." in n and "o_proj" in n)


def test_capacity_script_names_the_kind_of_each_first_error(world):
    """scripts/prm_capacity.py splits step AUC by the first wrong segment's kind: an arithmetic slip (right
    operands, wrong result), an operand error (a true equation on the wrong numbers), or the answer."""
    import importlib.util

    from pipeline.runtime.context import RunContext
    from pipeline.stages.prm.pools import parse_solutions

    spec = importlib.util.spec_from_file_location("prm_capacity", "scripts/prm_capacity.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    responses = [RIGHT, "step : 4 * 2 = 9 . step : 3 + 9 = 12 . answer : 12 .",  # slip, then unlabelled
                 "step : 3 + 4 = 7 . step : 7 * 2 = 14 . answer : 14 .",  # true equations, wrong operands
                 "step : 4 * 2 = 8 . step : 3 + 8 = 11 . answer : 12 ."]  # right steps, wrong answer
    sols = parse_solutions([PROMPT] * 4, responses, world, RunContext(out=Path(".")))
    assert mod.first_wrong_kinds(sols, world) == ["right"] * 3 + ["arith"] + ["operand"] + ["right", "right", "answer"]
    reads = [np.array([0.9, 0.9, 0.9, 0.9]), np.array([0.1, 0.5, 0.5, 0.5]), np.array([0.2, 0.5, 0.5, 0.5]),
             np.array([0.8, 0.8, 0.3, 0.5])]
    got = mod.aucs_by_kind(reads, sols, mod.first_wrong_kinds(sols, world))
    assert got["arith"] == 1.0 and got["operand"] == 1.0 and got["answer"] == 1.0 and got["all"] == 1.0
    # within-problem AUC: right against wrong answers of the same problem only (never across problems)
    scores = np.array([[0.9, 0.1, 0.5], [0.2, 0.3, 0.3]])
    correct = np.array([[1, 0, 0], [0, 1, 0]])
    assert mod.within_problem_auc(scores, correct) == pytest.approx((1 + 1 + 1 + 0.5) / 4)
    assert np.isnan(mod.within_problem_auc(scores[:1], np.ones((1, 3))))
