"""Selection/test split, checkpoint selection and the paired bootstrap on constructed cases."""

import numpy as np
import pytest

from pipeline.runtime.rundata import per_prompt_rows
from pipeline.stats.inference import (
    Checkpoints,
    choose_and_report,
    prompt_unit,
    select_checkpoints,
    split_prompts,
    verdict_text,
)
from pipeline.stats.power import paired_bootstrap

PROMPTS = tuple(f"what is {i} + {i % 7} ?" for i in range(200))


def _ck(method: str, gold: np.ndarray, kl: np.ndarray | None = None, prompts: tuple[str, ...] = PROMPTS
        ) -> Checkpoints:
    gold = np.atleast_2d(gold)
    kl = np.zeros_like(gold) if kl is None else np.broadcast_to(np.asarray(kl, float)[:, None], gold.shape).copy()
    return Checkpoints(method, tuple(f"{method} c{i}" for i in range(len(gold))), prompts, gold, kl)


def test_split_is_deterministic_disjoint_and_by_prompt():
    sel, test = split_prompts(PROMPTS)
    assert set(sel).isdisjoint(test) and set(sel) | set(test) == set(PROMPTS)
    assert 70 < len(test) < 130  # Binomial(200, 0.5): 4.2 sd either side
    assert split_prompts(PROMPTS) == (sel, test)
    sub_sel, sub_test = split_prompts(PROMPTS[::-1][:50])  # other prompts present or not, order: same side
    assert set(sub_test) == set(test) & set(PROMPTS[::-1][:50]) and set(sub_sel) <= set(sel)
    assert all(0.0 <= prompt_unit(p) < 1.0 for p in PROMPTS)
    with pytest.raises(ValueError, match="test_fraction"):
        split_prompts(PROMPTS, 1.0)


def test_select_checkpoints_budget_ties_and_none():
    gold, kl = np.array([0.5, 0.7, 0.7, 0.9]), np.array([0.0, 1.0, 0.5, 3.0])
    assert select_checkpoints(gold, kl, None) == 3
    assert select_checkpoints(gold, kl, 1.0) == 1  # tie 0.7 / 0.7 -> lower index
    assert select_checkpoints(gold, kl, 0.1) == 0
    assert select_checkpoints(gold, kl, -1.0) == -1
    batch = select_checkpoints(np.stack([gold, gold[::-1]]), np.stack([kl, kl[::-1]]), 1.0)
    assert batch.tolist() == [1, 1]


def test_selection_on_one_set_report_on_the_other():
    """Checkpoint 1 is best on the selection prompts, checkpoint 2 on the test prompts: the chosen one is 1,
    and what is reported is checkpoint 1's gold on the *test* prompts."""
    sel, test = split_prompts(PROMPTS)
    is_test = np.array([p in set(test) for p in PROMPTS])
    gold = np.full((3, len(PROMPTS)), 0.5)
    gold[1, ~is_test], gold[1, is_test] = 0.9, 0.4
    gold[2, ~is_test], gold[2, is_test] = 0.6, 0.8
    r = choose_and_report(_ck("m", gold), None, sel, test)
    assert r["setting"] == "m c1" and r["gold"] == pytest.approx(0.4) and r["selection_gold"] == pytest.approx(0.9)
    assert r["n_test"] == len(test) and r["n_selection"] == len(sel)


def test_held_out_selection_removes_the_winners_curse():
    """20 checkpoints of the same true gold 0.5: the best-on-the-same-prompts estimate is biased upward,
    the selected-on-selection, reported-on-test one is not (averaged over 200 replications)."""
    rng = np.random.default_rng(0)
    sel, test = split_prompts(PROMPTS)
    same, held = [], []
    for _ in range(200):
        gold = 0.5 + rng.normal(scale=0.2, size=(20, len(PROMPTS)))
        same.append(gold.mean(1).max())
        held.append(choose_and_report(_ck("m", gold), None, sel, test)["gold"])
    se_held = np.std(held, ddof=1) / np.sqrt(len(held))
    assert abs(np.mean(held) - 0.5) < 4 * se_held
    assert np.mean(same) - 0.5 > 10 * se_held  # E[max of 20 N(0, s)] = 1.87 s, s = 0.2 / sqrt(200)


def test_paired_bootstrap_recovers_a_known_difference_that_unpaired_errors_miss():
    """Prompt difficulty (sd 0.3) is shared by both methods; a is better by 0.05 with small per-prompt noise.
    The paired interval contains 0.05 and excludes 0; the unpaired sqrt(se_a^2 + se_b^2) interval does not."""
    rng = np.random.default_rng(1)
    base = rng.normal(0.5, 0.3, size=len(PROMPTS))
    a = _ck("a", base + 0.05 + rng.normal(scale=0.02, size=len(PROMPTS)))
    b = _ck("b", base + rng.normal(scale=0.02, size=len(PROMPTS)))
    v = paired_bootstrap([a], [b], None, n_boot=2000, seed=0)
    assert v["resolved"] and v["ci_low"] > 0 and v["ci_low"] < 0.05 < v["ci_high"]
    assert v["diff"] == pytest.approx(0.05, abs=0.01)
    _, test = split_prompts(PROMPTS)
    ga, gb = a.columns(test)[0][0], b.columns(test)[0][0]
    unpaired = 1.96 * np.hypot(ga.std(ddof=1), gb.std(ddof=1)) / np.sqrt(len(test))
    assert unpaired > v["diff"]  # the independent-errors interval would call this unresolved
    assert "**a** ahead of b" in verdict_text(v)


def test_paired_bootstrap_coverage():
    """Over 200 constructed replications with true difference 0.03, the 95% interval covers it about 95%
    of the time (binomial sd 1.5%: 4 sd either side)."""
    rng = np.random.default_rng(2)
    hits = 0
    for r in range(200):
        base = rng.normal(0.5, 0.2, size=len(PROMPTS))
        a = _ck("a", base + 0.03 + rng.normal(scale=0.1, size=len(PROMPTS)))
        b = _ck("b", base + rng.normal(scale=0.1, size=len(PROMPTS)))
        v = paired_bootstrap([a], [b], None, n_boot=500, seed=r)
        hits += v["ci_low"] <= 0.03 <= v["ci_high"]
    assert 0.89 <= hits / 200 <= 1.0


def test_identical_methods_are_not_resolved_and_budgets_apply():
    rng = np.random.default_rng(3)
    gold = rng.uniform(size=(3, len(PROMPTS)))
    a, b = _ck("a", gold, kl=[0.0, 1.0, 3.0]), _ck("b", gold, kl=[0.0, 1.0, 3.0])
    v = paired_bootstrap([a], [b], 2.0, n_boot=300)
    assert not v["resolved"] and v["diff"] == 0.0 and v["ci_low"] == v["ci_high"] == 0.0
    assert [s.split()[1] for s in v["a_settings"]] == [s.split()[1] for s in v["b_settings"]]
    assert "not resolved at this sample size" in verdict_text(v)
    c = _ck("c", gold, kl=[5.0, 6.0, 7.0])
    assert paired_bootstrap([a], [c], 2.0) is None  # c has no checkpoint within 2 nats


def test_budget_selection_is_redone_inside_the_draws():
    """b's second checkpoint has mean KL 1.0 +- noise around the budget 1.0: in about half the draws it is not
    eligible, so the draws disagree with the point estimate's choice, which a fixed choice would not show."""
    rng = np.random.default_rng(4)
    base = rng.normal(0.5, 0.1, size=len(PROMPTS))
    a = _ck("a", base[None, :].copy())
    kl_b = np.stack([np.zeros(len(PROMPTS)), 1.0 + rng.normal(scale=0.5, size=len(PROMPTS))])
    gold_b = np.stack([base - 0.2, base + 0.2])
    b = Checkpoints("b", ("b0", "b1"), PROMPTS, gold_b, kl_b)
    v = paired_bootstrap([a], [b], 1.0, n_boot=2000)
    # if b1 is always chosen the difference is -0.2, if never +0.2: the interval spans both
    assert v["ci_low"] == pytest.approx(-0.2, abs=0.03) and v["ci_high"] == pytest.approx(0.2, abs=0.03)
    assert not v["resolved"]


def test_seeds_are_resampled():
    """No prompt noise at all, but the seeds disagree (+0.1, +0.1, -0.1): one seed alone is resolved, the
    three together are not (the interval spans the seeds' spread)."""
    rng = np.random.default_rng(5)
    base = rng.normal(0.5, 0.1, size=len(PROMPTS))
    a = [_ck("a", base + e) for e in (0.1, 0.1, -0.1)]
    b = [_ck("b", base) for _ in range(3)]
    one = paired_bootstrap(a[:1], b[:1], None, n_boot=500)
    assert one["resolved"] and one["ci_low"] == pytest.approx(0.1)
    three = paired_bootstrap(a, b, None, n_boot=2000)
    assert three["diff"] == pytest.approx(0.1 / 3) and three["n_seeds"] == 3
    assert not three["resolved"] and three["ci_low"] == pytest.approx(-0.1) and three["ci_high"] > 0.09


def test_checkpoints_validate_shapes():
    with pytest.raises(ValueError, match="Checkpoints.gold"):
        Checkpoints("m", ("c0",), PROMPTS, np.zeros((2, len(PROMPTS))), np.zeros((1, len(PROMPTS))))
    with pytest.raises(ValueError, match="non-finite"):
        Checkpoints("m", ("c0",), PROMPTS[:2], np.array([[0.0, np.nan]]), np.zeros((1, 2)))


def test_per_prompt_rows_average_samples():
    rows = [{"prompt": "p", "gold": 1.0, "kl": 0.2, "proxy": 1.0},
            {"prompt": "p", "gold": 0.0, "kl": 0.4, "proxy": 0.0},
            {"prompt": "q", "gold": 0.5}]
    out = per_prompt_rows(7, rows)
    assert out[0] == {"step": 7, "prompt": "p", "gold": 0.5, "kl": pytest.approx(0.3), "n_samples": 2, "proxy": 0.5}
    assert out[1] == {"step": 7, "prompt": "q", "gold": 0.5, "kl": 0.0, "n_samples": 1}
