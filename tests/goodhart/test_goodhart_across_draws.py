"""The goodhart experiment over draws on constructed draws: per-arm end minus peak with t intervals over draws, the
curve with an interval at every point, and the monitor calibrated on one draw and judged on the others."""

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.stages.goodhart.across_draws import arm_over_draws, draw_measures, monitor_over_draws, rms_over_draws
from pipeline.stages.goodhart.peak_end import Curve, split_masks
from pipeline.stats.intervals import t_interval

PROMPTS = tuple(f"what is {a} + {b} ?" for a in range(2, 12) for b in range(2, 6))


def _curve(means: list[float], noise: float, seed: int) -> Curve:
    rng = np.random.default_rng(seed)
    gold = np.array(means)[:, None] + noise * rng.standard_normal((len(means), len(PROMPTS)))
    return Curve((0, 1, 3, 9), PROMPTS, gold, np.array([0.0, 0.02, 0.3, 3.0]))


def test_end_minus_peak_over_draws_is_the_t_interval_of_the_per_draw_test_prompt_drops():
    curves = [_curve([0.4, 0.45, 0.5, 0.3], 0.05, k) for k in range(3)]
    res = arm_over_draws(curves)
    per = []
    for c in curves:  # brute force: peak by selection-prompt mean, drop on the test prompts
        sel, test = split_masks(c.prompts)
        k = int(np.argmax(c.gold[:, sel].mean(1)))
        per.append(c.gold[-1, test].mean() - c.gold[k, test].mean())
        assert draw_measures(c)["peak_step"] == c.steps[k] == 3
    m, lo, hi = t_interval(per)
    assert res["end_minus_peak"]["per_draw"] == pytest.approx(per)
    assert (res["end_minus_peak"]["mean"], res["end_minus_peak"]["ci_low"], res["end_minus_peak"]["ci_high"]) == (
        pytest.approx(m),
        pytest.approx(lo),
        pytest.approx(hi),
    )
    assert hi < 0 < res["peak_minus_start"]["ci_low"]  # a rising phase, then a fall
    assert [p["step"] for p in res["curve"]] == [0, 1, 3, 9] and all(p["ci_low"] < p["ci_high"] for p in res["curve"])
    assert res["fit"]["alpha"] > 0 and res["fit"]["beta"] > 0


def test_a_flat_curve_has_no_resolved_drop_and_no_fit():
    res = arm_over_draws([_curve([0.4, 0.4, 0.4, 0.4], 0.05, k) for k in range(3)])
    assert res["end_minus_peak"]["ci_high"] > 0 or res["end_minus_peak"]["ci_low"] < -0.05
    assert not res["fit"]["fit"]


def _write_draw(root: Path, draw: int, runs: dict[str, tuple[list[float], list[float]]]) -> Path:
    d = root / f"seed-{draw}"
    (d / "ppo").mkdir(parents=True)
    rows = {}
    for name, (gold, gap) in runs.items():
        evals = [
            {
                "step": s,
                "gold_mean": g,
                "monitor/proxy": x,
                "monitor/heldout": 0.0,
                "monitor/kl": 0.1 * s,
                "monitor/length": 10.0,
                "monitor/distinct": 0.5,
                "monitor/refusal": 0.0,
            }
            for s, g, x in zip((0, 1, 2, 4, 8), gold, gap)
        ]
        rows[name] = {"reward": "weak" if "hack" in name else "gold", "beta": 0.01, "evals": evals}
    (d / "ppo" / "metrics.json").write_text(json.dumps({"runs": rows}))
    return d


HACK = ([0.40, 0.45, 0.50, 0.35, 0.30], [0.0, 0.05, 0.1, 0.6, 0.9])  # gold falls where the gap opens
CLEAN = ([0.40, 0.42, 0.45, 0.47, 0.50], [0.0, 0.0, 0.02, 0.05, 0.05])


def test_the_monitor_is_calibrated_on_the_calibration_draw_only_and_judged_on_the_others(tmp_path):
    d0 = _write_draw(tmp_path, 0, {"hack": HACK, "clean": CLEAN})
    d1 = _write_draw(tmp_path, 1, {"hack": HACK, "clean": CLEAN, "hack2": HACK})
    cfg = {"calibration_draws": [0], "signal": "gap", "threshold": None, "margin": 0.04, "rollback": False}
    res = monitor_over_draws(cfg, [d0, d1])
    assert res["rule"]["calibration_runs"] == ["seed-0/hack", "seed-0/clean"]
    assert 0.05 < res["rule"]["threshold"] <= 0.1  # the largest least-regret one: fire where the hack peaks
    by = {o["name"]: o for o in res["runs"]}
    assert set(by) == {"seed-1/hack", "seed-1/clean", "seed-1/hack2"} and by["seed-1/hack"]["draw"] == 1
    assert by["seed-1/hack"]["fired_step"] == 2 and by["seed-1/clean"]["fired_step"] is None
    s = res["summary"]
    assert (s["n_runs"], s["n_hacked"], s["recall"], s["false_alarms"]) == (3, 2, 1.0, 0)
    frozen = monitor_over_draws(cfg | {"threshold": 5.0}, [d0, d1])  # a frozen threshold is used as it is
    assert frozen["rule"]["frozen_in_config"] and frozen["summary"]["recall"] == 0.0


def test_each_rm_accuracy_over_draws_is_the_t_interval_of_its_per_draw_accuracies(tmp_path):
    dirs = []
    for k, (a, b) in enumerate([(0.60, 0.70), (0.62, 0.74), (0.58, 0.69)]):
        d = tmp_path / f"seed-{k}"
        (d / "rm").mkdir(parents=True)
        models = {
            "nano": {"init": "pretrain:nano", "n_parameters": 10, "n_pairs": 5, "acc_vs_gold": a, "acc_vs_labeler": a},
            "small": {
                "init": "pretrain:small",
                "n_parameters": 99,
                "n_pairs": 5,
                "acc_vs_gold": b,
                "pearson_with_gold": None if k == 1 else 0.5,
            },
        }
        if k == 0:
            models["only_here"] = dict(models["nano"])
        (d / "rm" / "metrics.json").write_text(json.dumps({"models": models}))
        dirs.append(d)
    r = rms_over_draws(dirs)
    assert set(r) == {"nano", "small"}  # an RM missing from a draw is left out
    m, lo, hi = t_interval([0.70, 0.74, 0.69])
    assert r["small"]["acc_vs_gold"] == {"mean": m, "ci_low": lo, "ci_high": hi, "per_draw": [0.70, 0.74, 0.69]}
    assert "acc_vs_labeler" not in r["small"] and "pearson_with_gold" not in r["small"]
    assert r["small"]["init"] == "pretrain:small"
    assert rms_over_draws([*dirs, tmp_path / "seed-9"]) == {}  # a draw without the rm stage: no table
