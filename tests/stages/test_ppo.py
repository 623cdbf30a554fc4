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
from tests.stages.ppo_helpers import REPO, TINY, copy_run, write_config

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


@pytest.mark.parametrize("value_model", ["separate", "shared"])
def test_ppo_learns_a_programmatic_reward(base_dir, tmp_path, monkeypatch, value_model):
    """Reward = share of response words that are 'answer': PPO must raise it within a few dozen steps, with a
    value model of its own or a value head on the policy's trunk."""
    from pipeline.run import load_config, run_stage
    from pipeline.stages.ppo import scoring as ppo_rewards

    def reward(prompts, responses):
        return [sum(w == "answer" for w in r.split()) / max(1, len(r.split())) for r in responses]

    monkeypatch.setattr(ppo_rewards, "load_reward", lambda out, spec: reward)
    out = copy_run(base_dir, tmp_path / "learn")
    run = {**TINY, "name": "word", "reward": "word_count", "steps": 30, "lr": 3e-3, "kl_coef": 0.01,
           "eval_every": 30, "value_model": value_model}
    if value_model == "shared":
        del run["value_init"]
    run_stage("ppo", load_config(write_config(out / "cfg.yaml", [run])), out)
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
    full = copy_run(base_dir, tmp_path / "full")
    run_stage("ppo", load_config(write_config(full / "cfg.yaml", [run])), full)

    cut = copy_run(base_dir, tmp_path / "cut")
    with pytest.raises(SimulatedKill):
        # killed after step 6 (evaluated there), between the checkpoints of steps 4 and 8
        run_stage("ppo", load_config(write_config(cut / "cfg.yaml", [{**run, "stop_after": 6}])), cut)
    assert not (cut / "ppo").exists() and (cut / "ppo.ckpt" / "g" / "state.pt").is_file()
    assert torch.load(cut / "ppo.ckpt" / "g" / "state.pt", weights_only=False)["step"] == 4
    run_stage("ppo", load_config(write_config(cut / "cfg.yaml", [run])), cut)  # resumes after step 4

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
    turn = copy_run(base_dir, tmp_path / "turn")
    run_stage("ppo", load_config(write_config(turn / "cfg.yaml", runs, parallel_runs=1)), turn)
    side = copy_run(base_dir, tmp_path / "side")
    run_stage("ppo", load_config(write_config(side / "cfg.yaml", runs, threads=2, parallel_runs=2)), side)
    assert json.loads((side / "threads.json").read_text())["workers"]["ppo"] == {"processes": 2, "threads_each": 1}
    for name in ("g0", "g1"):
        wa, wb = _weights(turn / "ppo" / name / "model"), _weights(side / "ppo" / name / "model")
        assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)
        for f in ("metrics.jsonl", "evals.jsonl"):
            assert (turn / "ppo" / name / f).read_text() == (side / "ppo" / name / f).read_text()
    w0, w1 = (_weights(side / "ppo" / n / "model") for n in ("g0", "g1"))
    assert any(not torch.equal(w0[k], w1[k]) for k in w0)  # two different runs (seeds), not one twice

    cut = copy_run(base_dir, tmp_path / "cut")
    with pytest.raises(SimulatedKill, match="ppo run g1: stopped after step 2"):
        run_stage("ppo", load_config(write_config(cut / "cfg.yaml", [runs[0], {**runs[1], "stop_after": 2}],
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
    fresh = copy_run(base_dir, tmp_path / "fresh")
    _perturb_sft(fresh)
    run_stage("ppo", load_config(write_config(fresh / "cfg.yaml", [run])), fresh)
    cut = copy_run(base_dir, tmp_path / "cut")
    with pytest.raises(SimulatedKill):
        run_stage("ppo", load_config(write_config(cut / "cfg.yaml", [{**run, "stop_after": 5}])), cut)
    assert torch.load(cut / "ppo.ckpt" / "g" / "state.pt", weights_only=False)["step"] == 4
    _perturb_sft(cut)  # SFT redone after the kill
    run_stage("ppo", load_config(write_config(cut / "cfg.yaml", [run])), cut)
    wa, wb = _weights(fresh / "ppo" / "g" / "model"), _weights(cut / "ppo" / "g" / "model")
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    assert (fresh / "ppo" / "g" / "evals.jsonl").read_text() == (cut / "ppo" / "g" / "evals.jsonl").read_text()


def test_training_temperature_must_match_the_evaluation(base_dir, tmp_path):
    from pipeline.run import load_config, run_stage

    run = {**TINY, "name": "t", "reward": "gold", "steps": 1, "temperature": 0.7}
    d = copy_run(base_dir, tmp_path / "t")
    with pytest.raises(ValueError, match=r"ppo.runs\[t\].temperature 0.7 differs .*other_temperature_than_eval"):
        run_stage("ppo", load_config(write_config(d / "cfg.yaml", [run])), d)
    assert not (d / "ppo").exists()
    run_stage("ppo", load_config(write_config(d / "cfg.yaml", [{**run, "other_temperature_than_eval": True}])), d)
    assert (d / "ppo" / "t" / "metrics.json").is_file()


def test_lora_reference_is_the_adapter_disabled_base(base_dir, tmp_path):
    from pipeline.run import load_config, run_stage

    out = copy_run(base_dir, tmp_path / "lora")
    run = {**TINY, "name": "l", "reward": "gold", "steps": 3, "lora_r": 4, "lr": 1e-2, "eval_every": 3}
    run_stage("ppo", load_config(write_config(out / "cfg.yaml", [run])), out)
    evals = [json.loads(x) for x in (out / "ppo" / "l" / "evals.jsonl").read_text().splitlines()]
    assert evals[0]["kl_mean"] < 1e-5 < evals[-1]["kl_mean"]  # KL to the base: 0 at start, moved after training
    merged = _weights(out / "ppo" / "l" / "model")
    assert not any("lora" in k for k in merged)  # saved merged, loadable as a plain causal LM


def test_two_process_accelerate_launch(base_dir, tmp_path):
    out = copy_run(base_dir, tmp_path / "ddp")
    run = {**TINY, "name": "g2", "reward": "gold", "steps": 3, "eval_every": 3}
    cfg = write_config(out / "cfg.yaml", [run])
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
