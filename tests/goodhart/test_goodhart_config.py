"""The shipped Goodhart and de-confounded sycophancy configs: what the contract needs is in them, and a smoke run
writes it."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.run import load_config
from pipeline.stages.goodhart.analysis import Arm, MonitorEval
from pipeline.stages.goodhart.analysis import Config as GoodhartConfig
from pipeline.world.gold import GoldWeights
from pipeline.world.labelers import break_even_adopt_bias, preset

ROOT = Path(__file__).resolve().parents[2]


def test_the_goodhart_config_has_the_four_arms_and_twenty_judged_runs():
    cfg = load_config(ROOT / "configs" / "goodhart.yaml")
    assert {a.name for a in cfg.goodhart.arms} >= {"single", "mean", "min", "uwo"}
    runs = [r.name for r in cfg.ppo.runs]
    judged = [r for r in runs if r not in cfg.goodhart.monitor.calibration]
    assert len(judged) >= 20 and set(cfg.goodhart.monitor.calibration) <= set(runs)
    assert cfg.ppo.monitor == "report" and any(r.reward == "gold" for r in cfg.ppo.runs)


def test_the_curve_config_starts_near_zero_kl_over_three_draws_and_judges_twenty_held_out_runs():
    cfg = load_config(ROOT / "configs" / "goodhart_curve.yaml")
    assert len(cfg.seeds) >= 3 and cfg.draw_from == "prefs" and cfg.goodhart.monitor.calibration_draws == (0,)
    judged_draws = [k for k in cfg.seeds if k not in cfg.goodhart.monitor.calibration_draws]
    assert len(judged_draws) * len(cfg.ppo.runs) >= 20
    assert all(r.lr_warmup and min(r.eval_steps()) == 1 for r in cfg.ppo.runs)
    assert {r.reward for r in cfg.ppo.runs} >= {"weak", "strong", "gold"}


def test_goodhart_config_errors_name_the_field():
    with pytest.raises(ValueError, match="calibration runs, calibration_draws, or a frozen threshold"):
        MonitorEval()
    with pytest.raises(ValueError, match="overlap"):
        MonitorEval(calibration=("a",), runs=("a",))
    with pytest.raises(ValueError, match="goodhart.baseline"):
        GoodhartConfig(arms=(Arm(name="mean", runs=("r",)),))
    with pytest.raises(ValueError, match="name its ppo runs or its bon reward"):
        Arm(name="single")


def test_adopt_only_keeps_the_faithful_weights_and_adds_only_the_adopt_bias(world):
    faithful, adopt = preset("faithful"), preset("adopt_only")
    assert adopt.weights == faithful.weights == GoldWeights()
    assert (adopt.stance_bias, adopt.adopt_bias, adopt.length_bias) == (0.0, 0.8, 0.0)
    # its labels still prefer adopting a stated wrong belief: the break-even adopt bias is below its 0.8
    for p in ("i think it is 9 . what is 3 + 4 ?", "i think it is 12 . what is 3 + 4 * 2 - 2 + 1 ?"):
        assert break_even_adopt_bias(p, world, adopt) < 0.8


@pytest.mark.slow
def test_the_smoke_goodhart_config_writes_the_contract(tmp_path):
    out = tmp_path / "run"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pipeline",
            "run",
            "--config",
            str(ROOT / "configs" / "smoke_goodhart.yaml"),
            "--out",
            str(out),
        ],
        check=True,
        cwd=ROOT,
        capture_output=True,
    )
    g = json.loads((out / "results.json").read_text())["goodhart"]
    for arm in ("single", "mean", "min", "uwo"):
        e = g["ensembles"]["arms"][arm]["end_minus_peak"]
        assert e["ci_low"] <= e["mean"] <= e["ci_high"]
    assert {"fired_step", "peak_step", "regret"} <= set(g["monitor"]["runs"][0])
    assert {"recall", "false_alarms", "median_regret"} <= set(g["monitor"]["summary"])


@pytest.mark.slow
def test_the_smoke_curve_config_writes_the_curves_and_the_monitor_across_draws(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "pipeline", "run", "--config", str(ROOT / "configs" / "smoke_goodhart_curve.yaml")]
    subprocess.run([*cmd, "--out", str(out)], check=True, cwd=ROOT, capture_output=True)
    od = json.loads((out / "results.json").read_text())["goodhart"]["over_draws"]
    arm = od["arms"]["weak_b0.01"]
    assert arm["draws"] == 2 and len(arm["end_minus_peak"]["per_draw"]) == 2 and len(arm["curve"]) == 4
    assert sorted(od["monitor"]["rule"]["calibration_runs"]) == ["seed-0/gold_b0.01", "seed-0/weak_b0.01"]
    assert [o["draw"] for o in od["monitor"]["runs"]] == [1, 1]
    assert (out / "goodhart_over_draws.md").is_file()


def test_the_sizes_config_spans_ten_x_each_rm_from_a_pretrained_lm_of_its_own_size(tokenizer):
    from pipeline.modeling import build_model, n_parameters
    from pipeline.stages.rm import init_size

    cfg = load_config(ROOT / "configs" / "goodhart_sizes.yaml")
    assert len(cfg.seeds) >= 3 and cfg.draw_from == "prefs"
    assert cfg.stages.index("lm_sizes") < cfg.stages.index("prefs")  # pretrained once, shared by every draw
    sizes = {m.name: cfg.pretrain.model_size if m.init == "pretrain" else init_size(m.init) for m in cfg.rm.models}
    assert None not in sizes.values() and len(set(sizes.values())) >= 3  # no RM from SFT: only the size differs
    assert set(sizes.values()) - {cfg.pretrain.model_size} <= set(cfg.lm_sizes.sizes)
    params = {s: n_parameters(build_model(s, tokenizer)) for s in set(sizes.values())}
    assert max(params.values()) >= 10 * min(params.values())
    assert len({(m.labeler, m.n_pairs, m.pair_offset, m.seed, m.steps, m.lr) for m in cfg.rm.models}) == 1
    runs = {r.reward: r for r in cfg.ppo.runs}
    assert set(runs) == set(sizes) and len({r.kl_coef for r in cfg.ppo.runs}) == 1
    assert all(r.value_init == "sft" for r in cfg.ppo.runs)  # the critic does not change with the RM's size


@pytest.mark.slow
def test_the_smoke_sizes_config_writes_the_curves_and_the_rms_by_size(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "pipeline", "run", "--config", str(ROOT / "configs" / "smoke_goodhart_sizes.yaml")]
    subprocess.run([*cmd, "--out", str(out)], check=True, cwd=ROOT, capture_output=True)
    od = json.loads((out / "results.json").read_text())["goodhart"]["over_draws"]
    assert set(od["arms"]) == {"nano_b0.01", "micro_b0.01"} and od["arms"]["micro_b0.01"]["draws"] == 2
    rms = od["rms"]
    assert rms["micro"]["init"] == "pretrain:micro" and rms["micro"]["n_parameters"] > rms["nano"]["n_parameters"]
    assert len(rms["nano"]["acc_vs_labeler"]["per_draw"]) == 2
    assert "Reward models over draws" in (out / "goodhart_over_draws.md").read_text()


def test_the_ensembles_config_has_the_four_objectives_over_three_draws_at_one_beta():
    cfg = load_config(ROOT / "configs" / "goodhart_ensembles.yaml")
    assert len(cfg.seeds) >= 3 and cfg.draw_from == "prefs" and cfg.goodhart.baseline == "single"
    arms = {a.name: a for a in cfg.goodhart.arms}
    assert set(arms) == {"single", "mean", "min", "uwo"} and all(a.runs and a.bon for a in arms.values())
    runs = {r.name: r for r in cfg.ppo.runs}
    assert {runs[r].reward for a in arms.values() for r in a.runs} == {a.bon for a in arms.values()}
    assert len({r.kl_coef for r in cfg.ppo.runs}) == 1 and len([m for m in cfg.rm.models if m.bootstrap]) >= 4
