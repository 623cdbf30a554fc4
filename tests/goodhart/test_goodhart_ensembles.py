"""Ensemble objectives as reward sources, the RMs they are made of, the peak / end analysis, the ppo.monitor key."""

import numpy as np
import pytest
import torch

from pipeline.reward_models import Ensemble
from pipeline.reward_spec import RewardSpec, combine_scores
from pipeline.stages.goodhart.peak_end import Curve, arm_summary, cluster_interval, compare, gold_at_kl, peak_index
from pipeline.stages.ppo.monitoring import monitor_action, monitor_result
from pipeline.stages.ppo.ppo_config import Config, PPORun
from pipeline.stages.rm import RMSpec, training_pairs


@pytest.mark.parametrize(
    "text, objective, lam, members",
    [
        ("a+b", "mean", 0.0, ("a", "b")),
        ("mean:a+b", "mean", 0.0, ("a", "b")),
        ("min:a+b+c", "min", 0.0, ("a", "b", "c")),
        ("uwo:0.5:a+b", "uwo", 0.5, ("a", "b")),
    ],
)
def test_an_ensemble_names_its_objective(text, objective, lam, members):
    s = RewardSpec.parse(text)
    assert (s.kind, s.objective, s.lam, s.members) == ("rm", objective, lam, members)


@pytest.mark.parametrize("bad", ["max:a+b", "uwo:a+b", "uwo:-1:a+b", "min:"])
def test_a_bad_objective_is_refused_naming_the_forms(bad):
    with pytest.raises(ValueError, match="objective|uwo|an RM name"):
        RewardSpec.parse(bad)
    with pytest.raises(ValueError, match=r"ppo.runs\[ppo\]\.reward"):
        PPORun(reward=bad)


def test_the_objectives_against_brute_force():
    rng = np.random.default_rng(0)
    s = rng.normal(size=(4, 7))
    for b in range(7):
        col = list(s[:, b])
        mean = sum(col) / 4
        std = (sum((x - mean) ** 2 for x in col) / 4) ** 0.5
        assert combine_scores(s, "mean")[b] == pytest.approx(mean)
        assert combine_scores(s, "min")[b] == pytest.approx(min(col))
        assert combine_scores(s, "uwo", 0.7)[b] == pytest.approx(mean - 0.7 * std)


def test_an_ensemble_callable_applies_its_objective():
    members = [lambda p, r, k=k: np.array([float(k), -float(k)]) for k in range(4)]
    assert np.allclose(Ensemble(members)(["x", "y"], ["a", "b"]), [1.5, -1.5])
    assert np.allclose(Ensemble(members, "min")(["x", "y"], ["a", "b"]), [0.0, -3.0])
    with pytest.raises(ValueError, match="objective"):
        Ensemble(members, "max")


class Pairs(list):
    def select(self, idx):
        return Pairs(self[i] for i in idx)


def test_rm_pairs_offset_and_bootstrap():
    data = Pairs(range(100))
    rows, n = training_pairs(data, RMSpec(n_pairs=30))
    assert list(rows) == list(range(30)) and n == 30  # the default: the first n pairs, as before
    rows, n = training_pairs(data, RMSpec(n_pairs=30, pair_offset=50))
    assert list(rows) == list(range(50, 80))
    a, _ = training_pairs(data, RMSpec(n_pairs=30, bootstrap=True, seed=1))
    b, _ = training_pairs(data, RMSpec(n_pairs=30, bootstrap=True, seed=2))
    assert set(a) <= set(range(30)) and len(a) == 30 and list(a) != list(b) and len(set(a)) < 30
    with pytest.raises(ValueError, match="pair_offset"):
        training_pairs(data, RMSpec(pair_offset=100))


def test_ppo_monitor_is_a_validated_key_and_off_by_default():
    assert Config().monitor == "off" and Config().monitor_rms == ()
    with pytest.raises(ValueError, match="ppo.monitor must be one of"):
        Config(monitor="maybe")
    with pytest.raises(ValueError, match="monitor_heldout"):
        Config(monitor="report")
    with pytest.raises(ValueError, match="monitor_threshold"):
        Config(monitor="stop", monitor_heldout="h")
    with pytest.raises(ValueError, match="monitor_signal"):
        Config(monitor="report", monitor_signal="vibes")
    assert Config(monitor="report", monitor_ensemble="a+b", monitor_heldout="h").monitor_rms == ("a", "b", "h")


def test_monitor_stop_and_rollback_act_on_the_evaluation_that_fired():
    policy = torch.nn.Linear(2, 1)
    kept: dict = {}
    evals = [{"step": 0, "monitor/fired": False}]
    assert monitor_action("rollback", evals, policy, kept, 0) == 0 and kept["step"] == 0
    before = policy.weight.detach().clone()
    with torch.no_grad():
        policy.weight.add_(1.0)
    evals.append({"step": 5, "monitor/fired": True})
    assert monitor_action("report", evals, policy, {}, 5) == 0
    assert monitor_action("rollback", evals, policy, kept, 5) == 5
    assert torch.equal(policy.weight, before)  # the policy of the evaluation before
    cfg = Config(monitor="rollback", monitor_heldout="h", monitor_threshold=0.5)
    assert monitor_result("rollback", evals, cfg) | {} == {
        "mode": "rollback",
        "signal": "gap",
        "threshold": 0.5,
        "fired_step": 5,
        "stopped_step": 5,
        "kept_step": 0,
    }


def _curve(gold, kl, prompts):
    return Curve(tuple(range(len(kl))), tuple(prompts), np.array(gold, dtype=float), np.array(kl, dtype=float))


def test_cluster_interval_resamples_identities_together():
    # two prompts of one expression (one cluster) and one other: the mean is over prompts, the draws over clusters
    m, lo, hi = cluster_interval(np.array([1.0, 1.0, 0.0]), np.array([0, 0, 1]), n_boot=4000)
    assert m == pytest.approx(2 / 3) and lo == pytest.approx(0.0) and hi == pytest.approx(1.0)


def test_peak_on_selection_end_minus_peak_on_test():
    prompts = [f"what is {a} + {b} ?" for a in range(6) for b in range(6)]
    c = _curve([[0.4] * 36, [0.6] * 36, [0.3] * 36], [0.0, 1.0, 4.0], prompts)
    sel = np.array([True] * 36)
    assert peak_index(c, sel) == 1
    s = arm_summary([c], (0.5, 2.0, 9.0), n_boot=200)
    assert s["peak_steps"] == [1] and s["end_minus_peak"]["mean"] == pytest.approx(-0.3)
    assert s["peak_minus_start"]["mean"] == pytest.approx(0.2) and s["peak_kl"] == pytest.approx(1.0)
    assert np.allclose(gold_at_kl(c, 0.5), 0.5) and np.allclose(gold_at_kl(c, 2.0), 0.6 - 0.3 / 3)
    assert s["gold_at_kl"]["9.0"] is None  # never reached
    flat = arm_summary([_curve([[0.4] * 36, [0.5] * 36, [0.5] * 36], [0.0, 1.0, 4.0], prompts)], (0.5,), n_boot=200)
    v = compare(flat, s, n_boot=200)
    assert (
        v["end_minus_peak"]["diff"] == pytest.approx(0.3) and v["end_minus_peak"]["verdict"] == "less_overoptimization"
    )
