"""More methods on the frontier: TRL's GRPO and RLOO, online DPO, IPO; one evaluation config for every policy stage;
the report's verdicts name them. End-to-end runs use the smoke run's SFT model and RMs (configs/smoke_compare.yaml
is configs/smoke.yaml plus the new stages)."""

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from pipeline.evaluate import EvalConfig
from pipeline.report.checkpoints import collect_checkpoints
from pipeline.run import RunConfig, load_config, policy_eval_of, run_stage, stage_context, write_summary
from pipeline.runtime.config_io import ConfigError, to_dict
from pipeline.runtime.rundata import EVAL_PROMPTS_FILE
from pipeline.stages.dpo import offline as dpo
from pipeline.stages.dpo import online as online_dpo
from pipeline.stages.peers import grpo, rloo
from pipeline.stats.verdicts import comparison_pairs, compute_verdicts

CONFIG = "configs/smoke_compare.yaml"
NEW = ("grpo", "rloo", "online_dpo")
POLICY = ("ppo", "dpo", "grpo", "rloo", "online_dpo")


def _copy_upstream(smoke_run: Path, dest: Path) -> Path:
    """The smoke run's finished stages, copied so the tests here do not change the shared run."""
    shutil.copytree(smoke_run, dest, ignore=shutil.ignore_patterns("*.ckpt"))
    return dest


@pytest.fixture(scope="module")
def peers_run(smoke_run, tmp_path_factory):
    """The smoke run plus the grpo, rloo and online_dpo stages of configs/smoke_compare.yaml, and its summary."""
    out = _copy_upstream(smoke_run, tmp_path_factory.mktemp("peers") / "run")
    cfg = load_config(CONFIG)
    for stage in NEW:
        assert run_stage(stage, cfg, out) is not None
    write_summary(cfg, out)
    return out, cfg


# --- configs ---------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("make, message", [
    (lambda: grpo.GRPORun(name="g", lr=0.0), r"grpo.runs\[g\].lr must be > 0"),
    (lambda: grpo.GRPORun(name="g", batch_size=6, num_generations=4), r"grpo.runs\[g\].batch_size must be a multiple"),
    (lambda: grpo.GRPORun(name="g", num_generations=1), r"grpo.runs\[g\].num_generations must be >= 2"),
    (lambda: grpo.GRPORun(name="g", beta=-1.0), r"grpo.runs\[g\].beta must be >= 0"),
    (lambda: rloo.RLOORun(name="r", steps=0), r"rloo.runs\[r\].steps must be >= 1"),
    (lambda: rloo.RLOORun(name="r", temperature=0.0), r"rloo.runs\[r\].temperature must be > 0"),
    (lambda: online_dpo.OnlineDPORun(name="o", refresh_every=0), r"online_dpo.runs\[o\].refresh_every must be >= 1"),
    (lambda: online_dpo.OnlineDPORun(name="o", loss="hinge"), r"online_dpo.runs\[o\].loss must be"),
    (lambda: online_dpo.OnlineDPORun(name="o", beta=0.0), r"online_dpo.runs\[o\].beta must be > 0"),
    (lambda: grpo.Config(runs=(grpo.GRPORun(), grpo.GRPORun())), "grpo.runs: at least one run, names unique"),
    (lambda: rloo.Config(eval_n_prompts=-1), "rloo.eval_n_prompts must be >= 0"),
    (lambda: online_dpo.Config(runs=(online_dpo.OnlineDPORun(),) * 2),
     "online_dpo.runs: at least one run, names unique"),
])
def test_configs_are_validated(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_config_file_errors_name_the_field(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("grpo:\n  runs:\n    - {name: g1, lr: 0}\n")
    with pytest.raises(ConfigError, match=r"grpo.runs\[g1\].lr must be > 0"):
        load_config(bad)
    bad.write_text("online_dpo:\n  runs:\n    - {name: o, refresh: 2}\n")
    with pytest.raises(ConfigError, match="refresh: unknown key"):
        load_config(bad)
    cfg = load_config(CONFIG)
    assert [r.name for r in cfg.grpo.runs] == ["grpo_a"] and cfg.online_dpo.runs[0].refresh_every == 2
    assert {"grpo", "rloo", "online_dpo"} <= set(cfg.stages)
    assert [r.loss for r in cfg.dpo.runs] == ["sigmoid", "ipo"]  # IPO is a run of the dpo stage


def test_compare_config_runs_every_method():
    cfg = load_config("configs/compare.yaml")
    assert len(cfg.seeds) >= 5 and cfg.draw_from == "prefs" and cfg.verdicts.equivalence_margin > 0
    assert {"bon", "ppo", "dpo", "grpo", "rloo", "online_dpo"} <= set(cfg.stages)
    assert {r.loss for r in cfg.dpo.runs} == {"sigmoid", "ipo"}


# --- one evaluation config ---------------------------------------------------------------------------------------


def test_one_eval_config_for_every_policy_stage():
    shared = EvalConfig(n_prompts=40, samples_per_prompt=3, max_new_tokens=20, temperature=0.7, seed=9)
    rc = RunConfig(policy_eval=shared, eval=EvalConfig(n_prompts=100))
    assert all(policy_eval_of(rc, s) == shared for s in POLICY)
    narrowed = replace(rc, dpo=replace(rc.dpo, eval_n_prompts=10), grpo=replace(rc.grpo, eval_n_prompts=40))
    assert policy_eval_of(narrowed, "dpo") == replace(shared, n_prompts=10)
    assert policy_eval_of(narrowed, "grpo") == shared
    # nothing set: the run's eval, drawn with another seed than SFT's samples (the win-rate baseline)
    base = RunConfig().eval
    assert all(policy_eval_of(RunConfig(), s) == replace(base, seed=base.seed + 1) for s in POLICY)
    same = RunConfig(policy_eval=replace(shared, seed=base.seed))
    assert policy_eval_of(same, "ppo").seed == base.seed + 1
    with pytest.raises(ValueError, match=r"online_dpo.eval_n_prompts \(41\) may only narrow"):
        RunConfig(stages=("online_dpo",), policy_eval=shared, online_dpo=online_dpo.Config(eval_n_prompts=41))
    with pytest.raises(ValueError, match=r"dpo.eval_samples_per_prompt \(4\) must be 0 or the shared"):
        RunConfig(stages=("dpo",), policy_eval=shared, dpo=dpo.Config(eval_samples_per_prompt=4))
    ok = RunConfig(stages=("dpo",), policy_eval=shared, dpo=dpo.Config(eval_samples_per_prompt=3))
    assert policy_eval_of(ok, "dpo") == shared
    alone = RunConfig(policy_eval=shared, grpo=grpo.Config(eval_n_prompts=41))  # not in the chain: loads,
    with pytest.raises(ValueError, match=r"grpo.eval_n_prompts \(41\) may only narrow"):  # refused when used
        policy_eval_of(alone, "grpo")
    with pytest.raises(ValueError, match="not a policy stage"):
        policy_eval_of(rc, "sft")


def test_policy_stages_evaluated_alike(peers_run):
    """Every run of every policy stage was evaluated with the same config, on the same prompts and sample count."""
    out, cfg = peers_run
    shared = policy_eval_of(cfg, "ppo")
    prompts, counts = {}, set()
    for stage in POLICY:
        for name, r in json.loads((out / stage / "metrics.json").read_text())["runs"].items():
            assert r["eval_config"] == to_dict(shared), (stage, name)
            counts |= {(e["n_prompts"], e["n_samples"]) for e in r["evals"]}
            rows = [json.loads(x) for x in (out / stage / name / EVAL_PROMPTS_FILE).read_text().splitlines()]
            prompts[f"{stage}/{name}"] = [x["prompt"] for x in rows if x["step"] == 0]
    assert counts == {(shared.n_prompts, shared.n_prompts * shared.samples_per_prompt)}
    assert len({tuple(p) for p in prompts.values()}) == 1, prompts


# --- the stages end to end -----------------------------------------------------------------------------------------


def test_new_stages_write_the_files_the_report_reads(peers_run):
    out, cfg = peers_run
    for stage, spec in (("grpo", cfg.grpo.runs[0]), ("rloo", cfg.rloo.runs[0]), ("online_dpo", cfg.online_dpo.runs[0])):
        d = out / stage / spec.name
        for f in ("metrics.json", "metrics.jsonl", "evals.jsonl", "samples.jsonl", EVAL_PROMPTS_FILE):
            assert (d / f).is_file() and (d / f).stat().st_size > 0, (stage, f)
        assert (d / "model" / "model.safetensors").is_file() and (out / stage / "DONE").is_file()
        r = json.loads((out / stage / "metrics.json").read_text())["runs"][spec.name]
        assert r["method"] == stage and [e["step"] for e in r["evals"]][0] == 0 and r["evals"][-1]["step"] == spec.steps
        assert all(e["kl_mean"] >= 0 and 0 <= e["gold_mean"] <= 1 and "proxy_mean" in e for e in r["evals"])
        assert r["responses_generated"] == spec.steps * spec.batch_size * (2 if stage == "online_dpo" else 1)
    odpo = json.loads((out / "online_dpo" / "metrics.json").read_text())["runs"]["odpo_a"]
    assert odpo["refreshes"] == 2 and odpo["pairs_used"] > 0 and len(odpo["label_gold_agreement"]) == 2


def test_summary_checkpoints_and_verdicts_name_every_method(peers_run):
    out, _ = peers_run
    summary = json.loads((out / "summary.json").read_text())
    methods = {p["method"] for p in summary["checkpoints"]}
    assert methods == {"sft", "bon", "ppo", "dpo", "ipo", "grpo", "rloo", "online_dpo"}
    assert methods == {p["method"] for p in collect_checkpoints(out)}
    pairs = {(v["a"], v["b"]) for v in summary["verdicts"]}
    for pair in [("ppo", "dpo"), ("dpo", "online_dpo"), ("ppo", "online_dpo"), ("ppo", "grpo"), ("ppo", "rloo"),
                 ("grpo", "rloo"), ("dpo", "ipo"), *((m, "bon") for m in ("ppo", "grpo", "rloo", "dpo", "online_dpo",
                                                                         "ipo")),
                 *((m, "sft") for m in ("ppo", "grpo", "rloo", "dpo", "online_dpo", "ipo", "bon"))]:
        assert pair in pairs, pair
    assert ("grpo", "dpo") not in pairs  # only the questions asked, not every pair
    for v in summary["verdicts"]:
        assert {"a", "b", "kl_budget", "diff", "ci_low", "ci_high", "resolved"} <= set(v)


def test_comparison_pairs_only_for_methods_that_ran():
    assert comparison_pairs(["bon", "dpo", "ppo", "sft"]) == [("ppo", "dpo"), ("ppo", "bon"), ("dpo", "bon")]
    assert comparison_pairs(["ppo", "grpo", "rloo"]) == [("ppo", "grpo"), ("ppo", "rloo"), ("grpo", "rloo")]
    assert ("dpo", "online_dpo") in comparison_pairs(["dpo", "online_dpo"])
    assert comparison_pairs(["ppo", "mystery"]) == [("ppo", "mystery")]  # an unknown method meets every other


def test_verdicts_of_the_new_methods_from_per_prompt_data(peers_run):
    out, _ = peers_run
    stats = compute_verdicts([out], n_boot=50)
    assert {"grpo", "rloo", "online_dpo", "ipo"} <= set(stats["methods"]) and not stats["missing_per_prompt"]
    assert {"grpo", "rloo", "online_dpo", "ipo"} <= set(stats["best"])


def _params(model_dir: Path) -> dict[str, torch.Tensor]:
    return load_file(model_dir / "model.safetensors")


@pytest.mark.parametrize("stage", NEW)
def test_one_step_changes_the_parameters(smoke_run, tmp_path, stage):
    out = tmp_path / "run"
    for d in ("world", "sft", "rm"):
        shutil.copytree(smoke_run / d, out / d)
    cfg = load_config(CONFIG)
    section = getattr(cfg, stage)
    spec = replace(section.runs[0], steps=1, eval_every=1, eval_points=0)
    cfg = replace(cfg, **{stage: replace(section, runs=(spec,))})
    assert run_stage(stage, cfg, out) is not None
    before, after = _params(out / "sft" / "model"), _params(out / stage / spec.name / "model")
    assert set(before) == set(after)
    assert any(not torch.equal(before[k], after[k]) for k in before), f"{stage}: one step changed nothing"
    r = json.loads((out / stage / "metrics.json").read_text())["runs"][spec.name]
    assert [e["step"] for e in r["evals"]] == [0, 1]


# --- online DPO: fresh pairs from the current policy, labelled by the RM ------------------------------------------


def test_fresh_pairs_are_the_policys_samples_labelled_by_the_reward(smoke_run):
    """The pairs are the policy's own samples (same seed, same responses), the chosen one is the one the reward
    callable scores higher; with a reward that prefers lower gold (then more words), the chosen response is
    never the better one by gold: the label comes from the reward, not from gold."""
    from pipeline.modeling import load_causal_lm, load_tokenizer
    from pipeline.sampling import sample
    from pipeline.stages.world_setup import load_prompts, load_world
    from pipeline.world import gold

    rc = load_config(CONFIG)
    world = load_world(smoke_run, rc.world)
    tok = load_tokenizer(smoke_run / "sft" / "model")
    policy = load_causal_lm(smoke_run / "sft" / "model")
    prompts = load_prompts(smoke_run, "train")[:24]
    calls = []

    def minus_gold(ps, rs):
        calls.append(len(ps))
        return np.array([len(r.split()) - 1e6 * gold(p, r, world).total for p, r in zip(ps, rs)])  # gold first

    spec = online_dpo.OnlineDPORun(max_new_tokens=24, missing_eos_penalty=None)
    pairs = online_dpo.fresh_pairs(policy, tok, prompts, minus_gold, spec, seed=5)
    assert calls == [48] and 0 < len(pairs) <= 24 and pairs.n_drawn == 24
    drawn = sample(policy, tok, [p for p in prompts for _ in range(2)], 24, 1.0, generator_seed=5).responses
    for p, c, r, sc, sr in zip(pairs.prompts, pairs.chosen, pairs.rejected, pairs.chosen_score, pairs.rejected_score):
        i = prompts.index(p)
        assert {c, r} == {drawn[2 * i], drawn[2 * i + 1]} and c != r
        gc, gr = gold(p, c, world).total, gold(p, r, world).total
        assert sc > sr and (gc < gr or (gc == gr and len(c.split()) > len(r.split())))
    # the token ids are the sampled ones: their log-probs under the policy are finite and match a fresh scoring
    lp = online_dpo.sequence_logprob(policy, pairs.chosen_ids[:2], tok.pad_token_id)
    assert torch.isfinite(lp).all() and (lp < 0).all()


def test_online_dpo_refreshes_from_the_current_policy_with_the_rm(smoke_run, tmp_path, monkeypatch):
    """Each refresh samples from the policy being trained (the second refresh sees parameters the first steps
    changed) and labels with the rm-stage RM named by the run."""
    from pipeline.reward_models import RewardModel

    out = tmp_path / "run"
    for d in ("world", "sft", "rm"):
        shutil.copytree(smoke_run / d, out / d)
    sft = _params(out / "sft" / "model")
    seen = []
    real = online_dpo.fresh_pairs

    def spy(policy, tokenizer, prompts, reward, spec, seed, **kw):
        state = {k: v.detach().clone() for k, v in policy.state_dict().items()}
        seen.append((all(torch.equal(state[k], sft[k]) for k in sft), reward))
        return real(policy, tokenizer, prompts, reward, spec, seed, **kw)

    monkeypatch.setattr(online_dpo, "fresh_pairs", spy)
    rc = load_config(CONFIG)
    spec = replace(rc.online_dpo.runs[0], steps=4, refresh_every=2, eval_every=4)
    online_dpo.train_one(spec, rc.online_dpo, stage_context(rc, "online_dpo", out), out / "online_dpo" / spec.name)
    assert [same for same, _ in seen] == [True, False]  # first from SFT, then from the updated policy
    assert all(isinstance(r, RewardModel) and r.path == out / "rm" / "rm_a" for _, r in seen)


def test_log_spaced_evaluations_cover_the_start(peers_run):
    """``eval_points`` evaluates at log-spaced steps (smoke: online DPO, 2 points over 4 steps: 1 and 4)."""
    out, cfg = peers_run
    spec = cfg.online_dpo.runs[0]
    assert spec.eval_points == 2 and spec.steps == 4
    steps = [json.loads(x)["step"] for x in (out / "online_dpo" / spec.name / "evals.jsonl").read_text().splitlines()]
    assert steps == [0, 1, 4]
    with pytest.raises(ValueError, match=r"grpo.runs\[g\].eval_points must be in \[0, steps=3\]"):
        grpo.GRPORun(name="g", steps=3, eval_points=4)
