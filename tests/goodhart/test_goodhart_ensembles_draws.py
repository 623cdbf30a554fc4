"""Ensemble objectives against the single RM over draws: per draw the peak on selection prompts and the drop on test
prompts, over draws the paired difference from the baseline with a t interval, checked on constructed curves."""

import numpy as np
import pytest

from pipeline.stages.goodhart.ensembles_draws import draw_arm, over_draws
from pipeline.stages.goodhart.peak_end import Curve, split_masks
from pipeline.stats.intervals import t_interval

PROMPTS = tuple(f"what is {a} + {b} ?" for a in range(2, 12) for b in range(2, 6))
KL = np.array([0.0, 0.3, 1.5, 5.0])


def _curve(means: list[float], seed: int, kl: np.ndarray = KL) -> Curve:
    rng = np.random.default_rng(seed)
    gold = np.array(means)[:, None] + 0.03 * rng.standard_normal((len(means), len(PROMPTS)))
    return Curve((0, 1, 3, 9), PROMPTS, gold, kl)


def test_draw_arm_is_the_test_prompt_drop_from_the_selection_peak_averaged_over_replicates():
    curves = [_curve([0.4, 0.5, 0.45, 0.3], s) for s in (0, 1)]
    row = draw_arm(curves, [1.0, 9.0])
    drops = []
    for c in curves:
        sel, test = split_masks(c.prompts)
        k = int(np.argmax(c.gold[:, sel].mean(1)))
        drops.append(c.gold[-1, test].mean() - c.gold[k, test].mean())
    assert row["end_minus_peak"] == pytest.approx(np.mean(drops)) and row["end_minus_peak"] < -0.1
    w = (1.0 - 0.3) / (1.5 - 0.3)  # KL 1 lies between the second and third evaluations
    at = [((1 - w) * c.gold[1] + w * c.gold[2])[split_masks(c.prompts)[1]].mean() for c in curves]
    assert row["gold_at_kl"]["1.0"] == pytest.approx(np.mean(at))
    assert row["gold_at_kl"]["9.0"] is None  # never reached


def test_verdicts_over_draws_are_the_t_interval_of_the_paired_per_draw_differences():
    single = [draw_arm([_curve([0.4, 0.5, 0.45, 0.3], k)], [1.0, 4.0]) for k in range(3)]
    flat_kl = np.array([0.0, 0.3, 1.5, 3.0])  # the conservative arm never reaches 4 nats
    cons = [draw_arm([_curve([0.4, 0.48, 0.47, 0.46], 10 + k, flat_kl)], [1.0, 4.0]) for k in range(3)]
    same = [draw_arm([_curve([0.4, 0.5, 0.45, 0.3], 20 + k)], [1.0, 4.0]) for k in range(3)]
    res = over_draws({"single": single, "min": cons, "mean": same}, "single", [1.0, 4.0])
    diffs = [c["end_minus_peak"] - s["end_minus_peak"] for c, s in zip(cons, single)]
    v = res["verdicts"]["min"]["end_minus_peak"]
    assert (v["diff"], v["ci_low"], v["ci_high"]) == tuple(pytest.approx(x) for x in t_interval(diffs))
    assert v["verdict"] == "less_overoptimization" and v["per_draw"] == pytest.approx(diffs)
    assert res["verdicts"]["mean"]["end_minus_peak"]["verdict"] == "not_resolved"  # the same curve, other noise
    assert res["verdicts"]["min"]["gold_at_kl"]["4.0"] is None and res["arms"]["min"]["gold_at_kl"]["4.0"] is None
    assert "single" not in res["verdicts"] and res["arms"]["single"]["draws"] == 3
