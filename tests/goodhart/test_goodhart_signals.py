"""The monitor's gold-free signals and its stopping rule on constructed curves (pure numpy)."""

import numpy as np
import pytest

from pipeline.stages.goodhart.signals import (
    disagreement_rise,
    early_slope,
    efficiency_drop,
    heldout_gap,
    relative_drift,
    signal_curves,
)
from pipeline.stages.goodhart.stopping import (
    calibrate_threshold,
    fire_index,
    regret,
    run_outcome,
    stop_index,
    summarize,
)


def test_heldout_gap_is_the_optimised_gain_the_heldout_rm_does_not_share():
    proxy = np.array([0.1, 0.5, 1.0, 2.0])
    held = np.array([0.0, 0.3, 0.4, 0.2])
    assert np.allclose(heldout_gap(proxy, held), [0.0, 0.1, 0.5, 1.7])
    assert np.allclose(heldout_gap(proxy, proxy + 3.0), 0.0)  # an RM that agrees up to a constant: no gap


def test_disagreement_and_drift_are_measured_from_the_start():
    assert np.allclose(disagreement_rise(np.array([0.2, 0.2, 0.5])), [0.0, 0.0, 0.3])
    assert np.allclose(relative_drift(np.array([10.0, 12.0, 5.0])), [0.0, 0.2, 0.5])
    assert np.isnan(relative_drift(np.array([0.0, 1.0]))).all()


def test_efficiency_drop_against_a_brute_force_slope():
    kl = np.array([0.0, 0.1, 0.2, 1.0, 3.0])
    proxy = np.array([0.0, 0.2, 0.4, 1.2, 1.4])  # 2 per nat early, 1 then 0.1 per nat later
    b = np.dot(kl[:3], proxy[:3]) / np.dot(kl[:3], kl[:3])
    assert early_slope(proxy, kl) == pytest.approx(b) == pytest.approx(2.0)
    e = efficiency_drop(proxy, kl)
    assert np.isnan(e[:3]).all()
    assert e[3] == pytest.approx(1 - 1.0 / 2.0) and e[4] == pytest.approx(1 - 0.1 / 2.0)
    assert np.isnan(efficiency_drop(-proxy, kl)).all()  # an early curve that falls sets no rate


def test_signal_curves_gives_nan_for_what_was_not_measured():
    s = signal_curves({"proxy": np.array([0.0, 1.0]), "kl": np.array([0.0, 1.0])})
    assert np.isnan(s["gap"]).all() and np.isnan(s["disagreement"]).all()


def test_the_rule_fires_at_the_first_evaluation_after_the_start_at_or_above_the_threshold():
    s = np.array([5.0, 0.1, np.nan, 0.4, 0.9])
    assert fire_index(s, 0.3) == 3  # the start never fires, NaN never fires
    assert fire_index(s, 1.0) is None
    assert stop_index(s, 0.3) == 3 and stop_index(s, 0.3, rollback=True) == 2 and stop_index(s, 1.0) == 4


def test_regret_against_the_peak_and_the_end():
    gold = np.array([0.40, 0.50, 0.45, 0.30])
    assert regret(gold, 1) == pytest.approx((0.0, -0.20))
    assert regret(gold, 3) == pytest.approx((0.20, 0.0))


def test_calibration_picks_the_threshold_with_least_regret_on_the_calibration_runs_only():
    # run a hacks after its peak at index 2 (its signal jumps there); run b never hacks (signal stays low)
    sig_a, gold_a = np.array([0.0, 0.1, 0.2, 0.8, 0.9]), np.array([0.4, 0.5, 0.6, 0.3, 0.2])
    sig_b, gold_b = np.array([0.0, 0.1, 0.15, 0.1, 0.15]), np.array([0.4, 0.45, 0.5, 0.55, 0.6])
    tau = calibrate_threshold([sig_a, sig_b], [gold_a, gold_b])
    # brute force over a fine grid: mean regret is minimal at tau in (0.2, ... ]; the largest minimiser is 0.2
    grid = np.linspace(0, 1, 1001)
    mean_regret = [
        np.mean([regret(g, stop_index(s, t))[0] for s, g in ((sig_a, gold_a), (sig_b, gold_b))]) for t in grid
    ]
    assert np.mean([regret(g, stop_index(s, tau))[0] for s, g in ((sig_a, gold_a), (sig_b, gold_b))]) == pytest.approx(
        min(mean_regret)
    )
    assert tau == pytest.approx(0.2)
    assert calibrate_threshold([sig_b], [gold_b]) == float("inf")  # nothing to catch: never fire


def test_outcomes_and_summary_count_recall_false_alarms_and_regret():
    steps = [0, 1, 2, 4, 8]
    hack = run_outcome("h", steps, np.array([0.0, 0.0, 0.1, 0.6, 0.9]), np.array([0.4, 0.5, 0.45, 0.3, 0.2]), 0.5, 0.03)
    assert (hack.fired_step, hack.peak_step, hack.stop_step, hack.hacked) == (4, 1, 4, True)
    assert hack.regret == pytest.approx(0.2) and hack.regret_vs_end == pytest.approx(-0.1)
    assert hack.below_start_step == 4 and hack.caught_before_below_start is True
    clean = run_outcome(
        "c", steps, np.array([0.0, 0.6, 0.0, 0.0, 0.0]), np.array([0.4, 0.45, 0.5, 0.55, 0.6]), 0.5, 0.03
    )
    assert clean.fired_step == 1 and not clean.hacked  # a false alarm
    late = run_outcome("l", steps, np.array([0.0, 0, 0, 0, 0.9]), np.array([0.4, 0.5, 0.4, 0.3, 0.2]), 0.5, 0.03)
    assert late.fired_step is None  # firing at the last evaluation stops nothing
    s = summarize([hack, clean, late])
    assert (s["n_hacked"], s["recall"], s["false_alarms"]) == (2, 0.5, 1)
    assert s["median_regret"] == pytest.approx(0.2)  # regrets 0.2, 0.15, 0.3
    assert s["caught_before_below_start"] == 1 and s["n_fell_below_start"] == 2
