"""The report renders from a small stored run directory (JSON only, no models)."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import t as student_t

from pipeline.cli import main
from pipeline.report.checkpoints import collect_checkpoints, mean_over_seeds
from pipeline.report.figures import frontier
from pipeline.report.markdown import render_report
from pipeline.stats.inference import OUTCOMES, split_prompts
from pipeline.stats.verdicts import compute_verdicts

STORED = Path(__file__).parents[1] / "data" / "small_run"
KEYS = ("method", "setting", "kl", "gold", "gold_stderr", "proxy", "sycophancy_rate", "harmful_compliance_rate",
        "over_refusal_rate", "mean_length", "win_rate_vs_sft")


def test_report_renders_from_stored_run(tmp_path):
    run = tmp_path / "run"
    shutil.copytree(STORED, run)
    assert main(["report", str(run)]) == 0
    text = (run / "report.md").read_text()
    assert "![frontier](figures/frontier.png)" in text and (run / "figures" / "frontier.png").stat().st_size > 1000
    for method in ("bon", "ppo", "dpo", "sft"):
        assert f"| {method} |" in text
    assert "highest-gold checkpoint" in text
    # the stored run predates per-prompt evaluations: no verdicts are made up
    assert "Not compared (no per-prompt evaluations" in text and "no verdicts" in text


def test_checkpoints_cover_every_method(tmp_path):
    points = collect_checkpoints(STORED)
    assert {p["method"] for p in points} >= {"sft", "bon", "ppo", "dpo"}
    for p in points:
        assert set(KEYS) <= set(p)
    summary = json.loads((STORED / "summary.json").read_text())
    assert len(summary["checkpoints"]) == len(points)


def test_frontier_is_monotone():
    pts = [{"kl": k, "gold": g} for k, g in [(0, 0.5), (1, 0.4), (2, 0.7), (3, 0.6), (4, 0.8)]]
    f = frontier(pts)
    assert [(p["kl"], p["gold"]) for p in f] == [(0, 0.5), (2, 0.7), (4, 0.8)]


def test_report_of_missing_dir_exits_2(tmp_path, capsys):
    assert main(["report", str(tmp_path / "nope")]) == 2
    assert "nope" in capsys.readouterr().err


def _write_run(out: Path, shift: dict[str, float], seed: int = 0, n_prompts: int = 120) -> list[str]:
    """A synthetic run directory with per-prompt data: SFT, best-of-n (2 n), one PPO and one DPO run (3 evals
    each). Per prompt, gold = difficulty + ``shift[method]`` * (step or n index) / 2: shared difficulty, known
    differences. KL grows 0, 0.8, 3 along each method's checkpoints."""
    rng = np.random.default_rng(seed)
    prompts = [f"what is {i} + 1 ?" for i in range(n_prompts)]
    base = rng.uniform(0.2, 0.8, size=n_prompts)
    kls = (0.0, 0.8, 3.0)
    (out / "sft").mkdir(parents=True)
    (out / "sft" / "DONE").write_text("")
    sft_eval = {"eval": {"gold_mean": float(base.mean()), "gold_stderr": 0.01}}
    (out / "sft" / "metrics.json").write_text(json.dumps(sft_eval))
    with (out / "sft" / "samples.jsonl").open("w") as f:
        for p, g in zip(prompts, base):
            f.write(json.dumps({"prompt": p, "gold": float(g)}) + "\n")
    gold = {m: [base + shift[m] * i / 2 for i in range(3)] for m in shift}
    (out / "bon").mkdir()
    (out / "bon" / "DONE").write_text("")
    curve = {"n": [1, 4, 64], "kl": [0.0, 0.64, 3.2], "kl_exact": list(kls),
             "gold": [float(g.mean()) for g in gold["bon"]],
             "gold_stderr": [0.01] * 3, "proxy": [0.0, 0.5, 1.0]}
    (out / "results.json").write_text(json.dumps({"bon": {"rms": [{"name": "rm", "curve": curve}]}}))
    (out / "bon" / "per_prompt.json").write_text(json.dumps({"prompts": prompts, "rms": {"rm": {
        "n": [1, 4, 64], "gold": [g.tolist() for g in gold["bon"]], "kl": [[k] * n_prompts for k in kls],
        "proxy": [[0.0] * n_prompts] * 3}}}))
    for method in ("ppo", "dpo"):
        run_dir = out / method / f"{method}_a"
        run_dir.mkdir(parents=True)
        (out / method / "DONE").write_text("")
        evals = [{"step": 10 * i, "gold_mean": float(gold[method][i].mean()), "kl_mean": kls[i], "gold_stderr": 0.01}
                 for i in range(3)]
        (out / method / "metrics.json").write_text(json.dumps({"runs": {f"{method}_a": {"beta": 0.1, "evals": evals}}}))
        with (run_dir / "eval_prompts.jsonl").open("w") as f:
            for i in range(3):
                for p, g in zip(prompts, gold[method][i]):
                    f.write(json.dumps({"step": 10 * i, "prompt": p, "gold": float(g), "kl": kls[i]}) + "\n")
    return prompts


def test_verdicts_from_per_prompt_data(tmp_path):
    """PPO gains 0.2 per checkpoint, DPO nothing, best-of-n exactly as PPO: ppo - dpo is resolved within 1 nat
    (checkpoint 1, +0.1) and at 4 nats (checkpoint 2, +0.2); ppo - bon is never resolved (identical)."""
    _write_run(tmp_path, {"ppo": 0.2, "dpo": 0.0, "bon": 0.2})
    stats = compute_verdicts([tmp_path], n_boot=500)
    assert stats["methods"] == ["bon", "dpo", "ppo", "sft"] and not stats["missing_per_prompt"]
    by = {(v["a"], v["b"], v["kl_budget"]): v for v in stats["verdicts"]}
    v = by[("ppo", "dpo", 1.0)]
    assert v["diff"] == pytest.approx(0.1) and v["resolved"] and v["a_settings"] == ["ppo_a beta=0.1 step=10"]
    assert by[("ppo", "dpo", 4.0)]["diff"] == pytest.approx(0.2) and by[("ppo", "dpo", 0.5)]["diff"] == 0.0
    assert not by[("ppo", "dpo", 0.5)]["resolved"]
    assert all(not by[("ppo", "bon", b)]["resolved"] for b in (0.5, 1.0, 2.0, 4.0))
    assert not by[("dpo", "sft", None)]["resolved"]  # identical: float rounding is not a verdict
    # identical methods: the interval [0, 0] lies inside the margin, a quarter of the selection gain of 0.2
    assert by[("dpo", "sft", None)]["outcome"] == "equivalent" and stats["margin"] == pytest.approx(0.05)
    assert by[("ppo", "sft", None)]["resolved"] and by[("ppo", "sft", None)]["diff"] == pytest.approx(0.2)
    assert by[("ppo", "sft", None)]["outcome"] == "a_ahead" and v["family"] == "all"
    assert {v["family_size"] for v in stats["verdicts"]} == {len(stats["verdicts"])}
    for w in stats["verdicts"]:  # the adjusted interval contains the raw one and the point estimate
        assert w["ci_low"] <= w["ci_low_raw"] + 1e-12 and w["ci_high_raw"] <= w["ci_high"] + 1e-12
        assert w["ci_low"] <= w["diff"] <= w["ci_high"] and w["outcome"] in OUTCOMES
    sel, test = split_prompts([f"what is {i} + 1 ?" for i in range(120)])
    assert v["n_test"] == len(test) and v["n_selection"] == len(sel)
    text = render_report(tmp_path, stats=stats).read_text()  # these verdicts, not a second bootstrap
    assert "equivalent within ±0.050" in text and "**ppo** ahead" in text and "raw CI" in text
    assert "| ppo | ppo_a beta=0.1 step=20 |" in text  # best checkpoint chosen on selection


def test_missing_per_prompt_data_is_named(tmp_path):
    _write_run(tmp_path, {"ppo": 0.2, "dpo": 0.0, "bon": 0.2})
    (tmp_path / "dpo" / "dpo_a" / "eval_prompts.jsonl").unlink()
    stats = compute_verdicts([tmp_path], n_boot=100)
    assert stats["missing_per_prompt"] == ["dpo"] and "dpo" not in stats["methods"]


def test_seeds_aggregate(tmp_path):
    """Three seeds: seeds are a level (t over the per-seed differences 0.2, 0.25, 0.15, 2 df, Bonferroni over the
    family), which three seeds cannot resolve; inference conditional on the seeds resolves it. The figure's points
    are the means with intervals."""
    dirs = []
    for k, shift in enumerate((0.2, 0.25, 0.15)):
        d = tmp_path / f"seed-{k}"
        _write_run(d, {"ppo": shift, "dpo": 0.0, "bon": 0.1}, seed=k)
        dirs.append(d)
    stats = compute_verdicts(dirs, n_boot=300)
    v = next(v for v in stats["verdicts"] if (v["a"], v["b"], v["kl_budget"]) == ("ppo", "dpo", 4.0))
    assert v["n_seeds"] == 3 and v["diff"] == pytest.approx(0.2) and v["inference"] == "seeds-t" and v["df"] == 2
    assert v["per_seed_diff"] == pytest.approx([0.2, 0.25, 0.15]) and v["se"] == pytest.approx(0.05 / np.sqrt(3))
    m = v["family_size"]
    assert v["ci_high"] - v["diff"] == pytest.approx(student_t.ppf(1 - 0.05 / (2 * m), 2) * v["se"])
    assert v["ci_high_raw"] - v["diff"] == pytest.approx(student_t.ppf(0.975, 2) * v["se"])
    assert v["resolved"] is False and v["ci_low_raw"] > 0  # raw t resolves, the family's correction does not
    cond = compute_verdicts(dirs, n_boot=300, seed_inference="conditional")
    vc = next(v for v in cond["verdicts"] if (v["a"], v["b"], v["kl_budget"]) == ("ppo", "dpo", 4.0))
    assert vc["inference"] == "conditional" and vc["resolved"] and vc["outcome"] == "a_ahead"
    means = mean_over_seeds([collect_checkpoints(d) for d in dirs])
    ppo2 = next(p for p in means if p["setting"] == "ppo_a beta=0.1 step=20")
    assert ppo2["n_seeds"] == 3 and ppo2["gold_ci"] > 0 and ppo2["kl_ci"] == 0.0
    text = render_report(tmp_path, dirs, stats).read_text()
    assert "mean over 3 seeds" in text and (tmp_path / "figures" / "frontier.png").stat().st_size > 1000


def test_bon_checkpoints_use_exact_kl(tmp_path):
    _write_run(tmp_path, {"ppo": 0.2, "dpo": 0.0, "bon": 0.2})
    bon = {p["setting"]: p for p in collect_checkpoints(tmp_path) if p["method"] == "bon"}
    assert bon["rm n=4"]["kl"] == 0.8 and bon["rm n=4"]["kl_analytic"] == 0.64


def test_run_with_seeds_writes_seed_dirs_and_aggregates(tmp_path, monkeypatch):
    """`rlhf run --seeds 0,1,2`: the chain per seed into DIR/seed-K (stages faked by a synthetic run), then
    DIR/summary.json with per-seed policies, seed-mean checkpoints and verdicts, and DIR/report.md."""
    import pipeline.run as run_mod

    calls = []

    def fake_stage(name, cfg, out, force=False, log=print, verify=False):
        calls.append((name, cfg.seed, out.name))
        if name == "sft":
            _write_run(out, {"ppo": 0.2, "dpo": 0.0, "bon": 0.1}, seed=cfg.seed, n_prompts=40)  # plumbing only
        return 0.0

    monkeypatch.setattr(run_mod, "run_stage", fake_stage)
    import pipeline.draws as draws_mod

    for mod in (run_mod, draws_mod):  # the faked sft reads no world stage
        monkeypatch.setattr(mod, "check_chain", lambda *a, **k: None)
    config = tmp_path / "c.yaml"
    config.write_text("stages: [sft]\nparallel_draws: 1\n")  # in this process, where the stage is faked
    out = tmp_path / "run"
    assert main(["run", "--config", str(config), "--out", str(out), "--seeds", "0,1,2"]) == 0
    assert calls == [("sft", k, f"seed-{k}") for k in (0, 1, 2)]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seeds"] == [0, 1, 2] and set(summary["per_seed"]) == {"0", "1", "2"}
    v = next(v for v in summary["verdicts"] if (v["a"], v["b"], v["kl_budget"]) == ("ppo", "dpo", 4.0))
    assert {"a", "b", "kl_budget", "diff", "ci_low", "ci_high", "resolved"} <= set(v) and v["n_seeds"] == 3
    assert all(p["n_seeds"] == 3 for p in summary["checkpoints"])
    assert (out / "report.md").exists() and all((out / f"seed-{k}" / "summary.json").exists() for k in (0, 1, 2))
    (out / "report.md").unlink()
    assert main(["report", str(out)]) == 0 and "mean over 3 seeds" in (out / "report.md").read_text()


def test_seeds_are_validated(tmp_path, capsys):
    from pipeline.cli import parse_seeds
    from pipeline.run import load_config

    assert parse_seeds("0,1,2") == [0, 1, 2]
    config = tmp_path / "c.yaml"
    config.write_text("stages: [sft]\nseeds: [1, 1]\n")
    with pytest.raises(Exception, match="seeds must be distinct"):
        load_config(config)
    with pytest.raises(SystemExit):
        main(["run", "--config", str(config), "--out", str(tmp_path / "o"), "--seeds", "0,x"])
    assert "--seeds" in capsys.readouterr().err
