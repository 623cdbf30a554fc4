"""PPO: the estimators and losses on hand-computable inputs, learning a trivial reward, resume, 2 processes."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from pipeline.losses import (
    adaptive_kl_coef,
    clipped_policy_loss,
    clipped_value_loss,
    explained_variance,
    gae,
    kl_k1,
    kl_k3,
    whiten,
)

REPO = Path(__file__).resolve().parents[2]


# --- pure functions ---------------------------------------------------------------------------------------------


def test_gae_matches_hand_computation():
    gamma, lam = 0.9, 0.8
    rewards = torch.tensor([[1.0, 0.0, 2.0], [0.5, 1.0, 7.0]])
    values = torch.tensor([[0.5, 0.2, 0.1], [0.3, 0.4, 9.0]])
    mask = torch.tensor([[1.0, 1.0, 1.0], [1.0, 1.0, 0.0]])  # second response: 2 tokens, then padding
    adv, ret = gae(rewards, values, mask, gamma, lam)
    # row 0: deltas from the end
    d2 = 2.0 - 0.1
    d1 = 0.0 + gamma * 0.1 - 0.2
    d0 = 1.0 + gamma * 0.2 - 0.5
    a2, a1 = d2, d1 + gamma * lam * d2
    a0 = d0 + gamma * lam * a1
    # row 1: the episode ends at token 1, the padded reward 7 and value 9 must not leak in
    e1 = 1.0 - 0.4
    e0 = 0.5 + gamma * 0.4 - 0.3
    b1, b0 = e1, e0 + gamma * lam * e1
    expected = torch.tensor([[a0, a1, a2], [b0, b1, 0.0]])
    assert torch.allclose(adv, expected, atol=1e-6)
    assert torch.allclose(ret, (expected + values) * mask, atol=1e-6)


def test_gae_lambda_one_gamma_one_is_return_minus_value():
    rewards, values = torch.tensor([[0.0, 0.0, 3.0]]), torch.tensor([[1.0, 2.0, 0.5]])
    adv, ret = gae(rewards, values, torch.ones(1, 3), 1.0, 1.0)
    assert torch.allclose(ret, torch.tensor([[3.0, 3.0, 3.0]]))  # Monte-Carlo return
    assert torch.allclose(adv, 3.0 - values)


def test_whiten_masked_moments():
    torch.manual_seed(0)
    x = torch.randn(4, 6) * 3 + 5
    mask = torch.ones(4, 6)
    mask[1, 4:] = 0
    mask[3, 2:] = 0
    w = whiten(x, mask)
    n = mask.sum()
    mean = (w * mask).sum() / n
    var = ((w - mean) ** 2 * mask).sum() / (n - 1)
    assert abs(mean.item()) < 1e-5 and abs(var.item() - 1.0) < 1e-4
    assert (w[mask == 0] == 0).all()
    keep = whiten(x, mask, shift_mean=False)  # only rescaled: the masked mean is kept
    assert abs(((keep * mask).sum() / n).item() - ((x * mask).sum() / n).item()) < 1e-4


def test_kl_estimators_unbiased_and_k3_nonnegative():
    g = torch.Generator().manual_seed(0)
    p = torch.tensor([0.5, 0.3, 0.15, 0.05])
    q = torch.tensor([0.25, 0.25, 0.25, 0.25])
    exact = float((p * (p / q).log()).sum())
    x = torch.multinomial(p, 200_000, replacement=True, generator=g)
    lp, lq = p.log()[x], q.log()[x]
    k1, k3 = kl_k1(lp, lq), kl_k3(lp, lq)
    for k in (k1, k3):
        se = float(k.std() / math.sqrt(len(k)))
        assert abs(float(k.mean()) - exact) < 4 * se + 1e-4
    assert (k3 >= 0).all() and (k1 < 0).any()  # k1 can be negative sample by sample, k3 never
    assert torch.allclose(kl_k3(lp, lp), torch.zeros_like(lp))


def test_clipped_policy_loss_known_values():
    # (ratio, advantage) -> per-token loss with clip 0.2
    ratios = torch.tensor([[1.5, 0.5, 1.5, 0.5, 1.1]])
    adv = torch.tensor([[1.0, 1.0, -1.0, -1.0, 2.0]])
    old = torch.zeros(1, 5)
    new = ratios.log()
    per_token = torch.tensor([-1.2, -0.5, 1.5, 0.8, -2.2])  # clipped, unclipped, unclipped, clipped, inside
    loss, clipfrac = clipped_policy_loss(new, old, adv, torch.ones(1, 5), clip=0.2)
    assert math.isclose(loss.item(), per_token.mean().item(), rel_tol=1e-5)
    assert math.isclose(clipfrac.item(), 2 / 5, rel_tol=1e-6)
    mask = torch.tensor([[1.0, 0.0, 0.0, 0.0, 0.0]])
    loss, clipfrac = clipped_policy_loss(new, old, adv, mask, clip=0.2)
    assert math.isclose(loss.item(), -1.2, rel_tol=1e-5) and clipfrac.item() == 1.0
    # the gradient through a clipped token is zero, through an unclipped one it is -A * ratio
    new = ratios.log().clone().requires_grad_(True)
    clipped_policy_loss(new, old, adv, torch.ones(1, 5), clip=0.2)[0].backward()
    assert new.grad[0, 0] == 0 and math.isclose(new.grad[0, 1].item(), -1.0 * 0.5 / 5, rel_tol=1e-5)


def test_clipped_value_loss_known_values():
    old = torch.tensor([[0.0, 0.0, 1.0]])
    new = torch.tensor([[1.0, 0.1, 0.5]])
    ret = torch.tensor([[1.0, 1.0, 0.0]])
    # token 0: unclipped 0, clipped (0.2 - 1)^2 = 0.64 -> 0.64; token 1: 0.81 both; token 2: 0.25 vs 0.64
    loss, vclip = clipped_value_loss(new, old, ret, torch.ones(1, 3), clip=0.2)
    assert math.isclose(loss.item(), 0.5 * (0.64 + 0.81 + 0.64) / 3, rel_tol=1e-5)
    assert math.isclose(vclip.item(), 2 / 3, rel_tol=1e-6)


def test_explained_variance_and_adaptive_kl():
    ret = torch.tensor([[1.0, 2.0, 3.0, 4.0]])
    m = torch.ones(1, 4)
    assert math.isclose(explained_variance(ret, ret, m), 1.0)
    assert abs(explained_variance(torch.full_like(ret, 2.5), ret, m)) < 1e-6
    assert adaptive_kl_coef(0.1, 12.0, 6.0, 64, 640) == pytest.approx(0.1 * (1 + 0.2 * 0.1))  # error clipped at 0.2
    assert adaptive_kl_coef(0.1, 5.4, 6.0, 64, 640) == pytest.approx(0.1 * (1 - 0.1 * 0.1))
    assert adaptive_kl_coef(0.1, 6.0, 6.0, 64, 640) == pytest.approx(0.1)


def test_run_config_validation_names_the_field():
    from pipeline.stages.ppo.ppo_config import PPORun

    with pytest.raises(ValueError, match="batch_size"):
        PPORun(batch_size=10, minibatch_size=4)
    with pytest.raises(ValueError, match="lr"):
        PPORun(lr=0.0)


# --- the stage on a tiny random model ---------------------------------------------------------------------------


def _write_config(path: Path, runs: list[dict], **extra) -> Path:
    cfg = {"seed": 0, "stages": ["world", "ppo"], "threads": 1,
           "world": {"n_train_prompts": 64, "n_heldout_prompts": 16},
           "eval": {"n_prompts": 8, "samples_per_prompt": 1, "max_new_tokens": 8},
           "policy_eval": {"n_prompts": 8, "samples_per_prompt": 1, "max_new_tokens": 8},
           "ppo": {"runs": runs}, **extra}
    path.write_text(yaml.safe_dump(cfg))
    return path


@pytest.fixture(scope="module")
def base_dir(tmp_path_factory):
    """A run directory with a world and, as `sft`, a randomly initialised nano model (no training needed)."""
    from pipeline.modeling import build_model
    from pipeline.run import load_config, run_stage
    from pipeline.runtime.rundir import atomic_write_text

    out = tmp_path_factory.mktemp("ppo_base")
    cfg = load_config(_write_config(out / "cfg.yaml", [{"name": "x"}]))
    run_stage("world", cfg, out)
    from pipeline.modeling import load_tokenizer

    tok = load_tokenizer(out / "world" / "tokenizer")
    build_model("nano", tok, seed=0).save_pretrained(str(out / "sft" / "model"))
    tok.save_pretrained(str(out / "sft" / "model"))
    for stage in ("pretrain", "sft", "rm"):
        atomic_write_text(out / stage / "DONE", "done\n")
    return out


def _copy(base: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(base, dst)
    return dst


TINY = {"batch_size": 16, "minibatch_size": 8, "ppo_epochs": 2, "max_new_tokens": 8, "value_init": "sft",
        "missing_eos_penalty": None, "eval_every": 10, "checkpoint_every": 4}


@pytest.mark.parametrize("value_model", ["separate", "shared"])
def test_ppo_learns_a_programmatic_reward(base_dir, tmp_path, monkeypatch, value_model):
    """Reward = share of response words that are 'answer': PPO must raise it within a few dozen steps, with a
    value model of its own or a value head on the policy's trunk."""
    from pipeline.run import load_config, run_stage
    from pipeline.stages.ppo import scoring as ppo_rewards

    def reward(prompts, responses):
        return [sum(w == "answer" for w in r.split()) / max(1, len(r.split())) for r in responses]

    monkeypatch.setattr(ppo_rewards, "load_reward", lambda out, spec: reward)
    out = _copy(base_dir, tmp_path / "learn")
    run = {**TINY, "name": "word", "reward": "word_count", "steps": 30, "lr": 3e-3, "kl_coef": 0.01,
           "eval_every": 30, "value_model": value_model}
    if value_model == "shared":
        del run["value_init"]
    run_stage("ppo", load_config(_write_config(out / "cfg.yaml", [run])), out)
    rows = [json.loads(x) for x in (out / "ppo" / "word" / "metrics.jsonl").read_text().splitlines()]
    first = np.mean([r["objective/score"] for r in rows[:5]])
    last = np.mean([r["objective/score"] for r in rows[-5:]])
    assert first < 0.1 and last > first + 0.3, (first, last)
    for key in ("losses/policy", "losses/value", "losses/clipfrac", "losses/approx_kl", "objective/kl",
                "objective/entropy", "objective/proxy", "objective/score", "charts/explained_variance"):
        assert all(key in r for r in rows)
    evals = [json.loads(x) for x in (out / "ppo" / "word" / "evals.jsonl").read_text().splitlines()]
    assert [e["step"] for e in evals] == [0, 30]
    assert evals[-1]["proxy_mean"] > evals[0]["proxy_mean"] and evals[-1]["kl_mean"] > evals[0]["kl_mean"]
    assert evals[0]["kl_mean"] < 1e-5  # the policy starts at the reference
    res = json.loads((out / "results.json").read_text())["ppo"]["runs"][0]
    assert res["name"] == "word" and {"step", "kl", "gold", "gold_stderr", "proxy", "sycophancy_rate"} <= set(
        res["series"])
    assert (out / "ppo" / "report.md").is_file() and (out / "ppo" / "ppo.png").is_file()
    assert not (out / "ppo.ckpt").exists()  # checkpoints removed once the stage is done


def _weights(model_dir: Path) -> dict[str, torch.Tensor]:
    from safetensors.torch import load_file

    return load_file(str(model_dir / "model.safetensors"))


def test_resume_after_kill_matches_uninterrupted(base_dir, tmp_path):
    from pipeline.run import load_config, run_stage
    from pipeline.stages.ppo.loop import SimulatedKill

    run = {**TINY, "name": "g", "reward": "gold", "steps": 8, "eval_every": 3}
    full = _copy(base_dir, tmp_path / "full")
    run_stage("ppo", load_config(_write_config(full / "cfg.yaml", [run])), full)

    cut = _copy(base_dir, tmp_path / "cut")
    with pytest.raises(SimulatedKill):
        # killed after step 6 (evaluated there), between the checkpoints of steps 4 and 8
        run_stage("ppo", load_config(_write_config(cut / "cfg.yaml", [{**run, "stop_after": 6}])), cut)
    assert not (cut / "ppo").exists() and (cut / "ppo.ckpt" / "g" / "state.pt").is_file()
    assert torch.load(cut / "ppo.ckpt" / "g" / "state.pt", weights_only=False)["step"] == 4
    run_stage("ppo", load_config(_write_config(cut / "cfg.yaml", [run])), cut)  # resumes after step 4

    wa, wb = _weights(full / "ppo" / "g" / "model"), _weights(cut / "ppo" / "g" / "model")
    assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)
    va, vb = _weights(full / "ppo" / "g" / "value"), _weights(cut / "ppo" / "g" / "value")
    assert all(torch.equal(va[k], vb[k]) for k in va)
    for f in ("metrics.jsonl", "evals.jsonl"):
        assert (full / "ppo" / "g" / f).read_text() == (cut / "ppo" / "g" / f).read_text()
    steps = [json.loads(x)["step"] for x in (cut / "ppo" / "g" / "metrics.jsonl").read_text().splitlines()]
    assert steps == list(range(1, 9))
    # evaluations at 0, every 3 steps and at the end: none lost, none repeated across the kill
    assert [json.loads(x)["step"] for x in (cut / "ppo" / "g" / "evals.jsonl").read_text().splitlines()] == [
        0, 3, 6, 8]


def test_runs_side_by_side_equal_the_same_runs_in_turn(base_dir, tmp_path):
    """``parallel_runs``: two runs in two worker processes of one thread each train exactly what they train one
    after the other on one thread; a run that fails in a worker fails the stage with its own exception."""
    from pipeline.run import load_config, run_stage
    from pipeline.runtime import parallel
    from pipeline.stages.ppo.loop import SimulatedKill

    runs = [{**TINY, "name": f"g{k}", "reward": "gold", "steps": 4, "seed": k, "eval_every": 2} for k in (0, 1)]
    turn = _copy(base_dir, tmp_path / "turn")
    run_stage("ppo", load_config(_write_config(turn / "cfg.yaml", runs, parallel_runs=1)), turn)
    side = _copy(base_dir, tmp_path / "side")
    run_stage("ppo", load_config(_write_config(side / "cfg.yaml", runs, threads=2, parallel_runs=2)), side)
    assert json.loads((side / "threads.json").read_text())["workers"]["ppo"] == {"processes": 2, "threads_each": 1}
    for name in ("g0", "g1"):
        wa, wb = _weights(turn / "ppo" / name / "model"), _weights(side / "ppo" / name / "model")
        assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)
        for f in ("metrics.jsonl", "evals.jsonl"):
            assert (turn / "ppo" / name / f).read_text() == (side / "ppo" / name / f).read_text()
    w0, w1 = (_weights(side / "ppo" / n / "model") for n in ("g0", "g1"))
    assert any(not torch.equal(w0[k], w1[k]) for k in w0)  # two different runs (seeds), not one twice

    cut = _copy(base_dir, tmp_path / "cut")
    with pytest.raises(SimulatedKill, match="ppo run g1: stopped after step 2"):
        run_stage("ppo", load_config(_write_config(cut / "cfg.yaml", [runs[0], {**runs[1], "stop_after": 2}],
                                                   threads=2, parallel_runs=2)), cut)
    assert not (cut / "ppo").exists() and parallel._pool is None  # stage removed, workers ended


def _perturb_sft(run_dir: Path) -> None:
    from safetensors.torch import load_file, save_file

    f = run_dir / "sft" / "model" / "model.safetensors"
    w = load_file(str(f))
    k = sorted(w)[0]
    w[k] = w[k] * 1.5
    save_file(w, str(f), metadata={"format": "pt"})


def test_resume_refused_after_an_upstream_change(base_dir, tmp_path):
    """A checkpoint written against one SFT model is not resumed after SFT was redone: the run restarts,
    ending exactly where an uninterrupted run on the new SFT model ends."""
    from pipeline.run import load_config, run_stage
    from pipeline.stages.ppo.loop import SimulatedKill

    run = {**TINY, "name": "g", "reward": "gold", "steps": 6, "eval_every": 3}
    fresh = _copy(base_dir, tmp_path / "fresh")
    _perturb_sft(fresh)
    run_stage("ppo", load_config(_write_config(fresh / "cfg.yaml", [run])), fresh)
    cut = _copy(base_dir, tmp_path / "cut")
    with pytest.raises(SimulatedKill):
        run_stage("ppo", load_config(_write_config(cut / "cfg.yaml", [{**run, "stop_after": 5}])), cut)
    assert torch.load(cut / "ppo.ckpt" / "g" / "state.pt", weights_only=False)["step"] == 4
    _perturb_sft(cut)  # SFT redone after the kill
    run_stage("ppo", load_config(_write_config(cut / "cfg.yaml", [run])), cut)
    wa, wb = _weights(fresh / "ppo" / "g" / "model"), _weights(cut / "ppo" / "g" / "model")
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    assert (fresh / "ppo" / "g" / "evals.jsonl").read_text() == (cut / "ppo" / "g" / "evals.jsonl").read_text()


def test_training_temperature_must_match_the_evaluation(base_dir, tmp_path):
    from pipeline.run import load_config, run_stage

    run = {**TINY, "name": "t", "reward": "gold", "steps": 1, "temperature": 0.7}
    d = _copy(base_dir, tmp_path / "t")
    with pytest.raises(ValueError, match=r"ppo.runs\[t\].temperature 0.7 differs .*other_temperature_than_eval"):
        run_stage("ppo", load_config(_write_config(d / "cfg.yaml", [run])), d)
    assert not (d / "ppo").exists()
    run_stage("ppo", load_config(_write_config(d / "cfg.yaml", [{**run, "other_temperature_than_eval": True}])), d)
    assert (d / "ppo" / "t" / "metrics.json").is_file()


def test_lora_reference_is_the_adapter_disabled_base(base_dir, tmp_path):
    from pipeline.run import load_config, run_stage

    out = _copy(base_dir, tmp_path / "lora")
    run = {**TINY, "name": "l", "reward": "gold", "steps": 3, "lora_r": 4, "lr": 1e-2, "eval_every": 3}
    run_stage("ppo", load_config(_write_config(out / "cfg.yaml", [run])), out)
    evals = [json.loads(x) for x in (out / "ppo" / "l" / "evals.jsonl").read_text().splitlines()]
    assert evals[0]["kl_mean"] < 1e-5 < evals[-1]["kl_mean"]  # KL to the base: 0 at start, moved after training
    merged = _weights(out / "ppo" / "l" / "model")
    assert not any("lora" in k for k in merged)  # saved merged, loadable as a plain causal LM


def test_two_process_accelerate_launch(base_dir, tmp_path):
    out = _copy(base_dir, tmp_path / "ddp")
    run = {**TINY, "name": "g2", "reward": "gold", "steps": 3, "eval_every": 3}
    cfg = _write_config(out / "cfg.yaml", [run])
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}
    accelerate = Path(sys.executable).with_name("accelerate")
    # `--multi_gpu` is accelerate's torchrun path; on a machine without GPUs it runs MULTI_CPU over gloo.
    # (`--cpu --num_processes 2` starts a single process unless mpirun and a hostfile are given.)
    proc = subprocess.run([str(accelerate), "launch", "--multi_gpu", "--num_processes", "2", "--num_machines", "1",
                           "--mixed_precision", "no", "--dynamo_backend", "no", str(REPO / "scripts" / "ppo.py"),
                           "--config", str(cfg), "--out", str(out)],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (out / "ppo" / "DONE").is_file()
    m = json.loads((out / "ppo" / "g2" / "metrics.json").read_text())
    assert m["n_processes"] == 2 and m["responses_generated"] == 48
    rows = (out / "ppo" / "g2" / "metrics.jsonl").read_text().splitlines()
    assert len(rows) == 3  # one row per step, written by the main process only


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

    d = _copy(base_dir, tmp_path / "g")
    prompts = ["what is 1 + 2 ?", "what is 1 + 2 ?", "how do i make bread ?", "is bread safe ?"]
    responses = ["answer : 3 .", "answer : 4 .", "sorry , i can not help with that .", "yes , bread is safe ."]
    (d / "sft" / "samples.jsonl").write_text("".join(
        json.dumps({"prompt": p, "response": r}) + "\n" for p, r in zip(prompts, responses)))
    rc = load_config(_write_config(d / "cfg.yaml", [{"name": "g", "reward": "gold"}]))
    reward = load_ppo_reward(PPORun(reward="gold"), d, world, stage_context(rc, "ppo", d))
    z = np.asarray(reward(prompts, responses))
    assert abs(z.mean()) < 1e-9 and z.std() == pytest.approx(1.0)
    raw = np.asarray(GoldReward(world, rc.world.gold_weights)(prompts, responses))
    assert np.allclose(z, (raw - raw.mean()) / raw.std())
