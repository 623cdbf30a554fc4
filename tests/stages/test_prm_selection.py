"""The prm stage's selection over seeds: selector scores, per-problem best-of-N tables, curves with t
intervals over seeds, and the verdicts in the project's format, checked against brute force and known cases."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from pipeline.stages.prm import selection as S
from pipeline.stages.prm.prm_config import Config, Solution


def sol(ends: int, answer: int | None, correct: float = 0.0, process: float = 0.0) -> Solution:
    return Solution("what is 1 + 1 ?", "", 1, 2, answer, list(range(ends)), [True] * ends, True, correct, process)


def test_selector_scores_read_segments_and_eos():
    sols = [sol(2, 3), sol(2, None), sol(1, 5)]
    probs = [np.array([0.9, 0.5, 0.7]), np.array([0.9, 0.9, 0.9]), np.array([0.4, 0.2])]
    assert S.selector_scores(probs, sols, "prm_min").tolist() == pytest.approx([0.5, -np.inf, 0.4])
    assert S.selector_scores(probs, sols, "prm_product").tolist() == pytest.approx([0.45, -np.inf, 0.4])
    assert S.selector_scores(probs, sols, "orm").tolist() == pytest.approx([0.7, -np.inf, 0.2])
    assert S.selector_scores(probs, sols, "orm_min").tolist() == pytest.approx([0.5, -np.inf, 0.4])


def test_bon_table_matches_brute_force_over_subsets():
    rng = np.random.default_rng(0)
    P, N = 3, 6
    vals = {"accuracy": rng.integers(0, 2, (P, N)).astype(float), "process_correct": rng.integers(0, 2, (P, N)) * 1.0}
    sel = rng.normal(size=(P, N))
    answers = [[int(a) for a in rng.integers(0, 3, N)] for _ in range(P)]
    t = S.bon_table({"x": sel, "pass_at_n": vals["accuracy"], "majority": None}, vals, answers, [1, 3, 6], 50, 0)
    for p in range(P):
        for n in (1, 3, 6):
            subsets = list(itertools.combinations(range(N), n))
            brute = np.mean([vals["accuracy"][p][max(c, key=lambda i: sel[p][i])] for c in subsets])
            assert t["x"][n]["accuracy"][p] == pytest.approx(brute)
            assert t["pass_at_n"][n]["accuracy"][p] == pytest.approx(np.mean([vals["accuracy"][p][list(c)].max()
                                                                             for c in subsets]))
        assert t["pass_at_n"][1]["accuracy"][p] == pytest.approx(vals["accuracy"][p].mean())
    assert all(0 <= t["majority"][n]["accuracy"][p] <= 1 for n in (1, 3, 6) for p in range(P))


def _tables(diffs: list[float], P: int = 40, seed: int = 0) -> list[dict]:
    rng = np.random.default_rng(seed)
    out = []
    for d in diffs:
        base = rng.uniform(0.2, 0.6, P)
        out.append({"prm_min": {4: {"accuracy": base + d, "process_correct": base + d}},
                    "orm": {4: {"accuracy": base, "process_correct": base}},
                    "majority": {4: {"accuracy": base + rng.normal(0, 0.3, P), "process_correct": base}}})
    return out


def test_verdicts_format_and_outcomes():
    problems = [f"what is {i} + 1 ?" for i in range(40)]
    vs = S.verdicts(_tables([0.10, 0.12, 0.11]), problems, 4, margin=0.03, seed_inference="t")
    assert len(vs) == 4 and {v["metric"] for v in vs} == {"accuracy", "process_correct"}
    keys = {"a", "b", "diff", "ci_low", "ci_high", "ci_low_raw", "ci_high_raw", "family_size", "mde", "outcome"}
    for v in vs:
        assert keys <= set(v) and v["family_size"] == 2 and v["inference"] == "seeds-t" and v["df"] == 2
        assert v["ci_low"] <= v["ci_low_raw"] <= v["diff"] <= v["ci_high_raw"] <= v["ci_high"]
    orm = next(v for v in vs if v["b"] == "orm" and v["metric"] == "accuracy")
    assert orm["diff"] == pytest.approx(0.11) and orm["outcome"] == "a_ahead"
    same = next(v for v in S.verdicts(_tables([0.0, 0.0, 0.0]), problems, 4, 0.03, seed_inference="t")
                if v["b"] == "orm" and v["metric"] == "accuracy")
    assert same["outcome"] == "equivalent"  # identical on every seed: the interval is 0 wide, inside the margin
    noisy = next(v for v in S.verdicts(_tables([0.3, -0.3, 0.02]), problems, 4, 0.03, seed_inference="t")
                 if v["b"] == "orm")
    assert noisy["outcome"] == "not_resolved"  # seeds disagree: t over 3 seeds cannot resolve it
    one = S.verdicts(_tables([0.1]), problems, 4, 0.03)  # one seed: the paired bootstrap over problems
    assert all(v["inference"] == "prompts" for v in one)


def test_two_stage_bootstrap_keeps_the_problems_variance():
    problems = [f"what is {i} + 1 ?" for i in range(40)]
    rng = np.random.default_rng(1)
    base = rng.uniform(0.2, 0.6, 40)
    noise = rng.normal(0, 0.3, 40)  # per-problem differences that every seed shares: only problems vary them
    noise -= noise.mean()
    tables = [{"prm_min": {4: {"accuracy": base + noise, "process_correct": base}},
               "majority": {4: {"accuracy": base, "process_correct": base}}} for _ in range(3)]
    t = next(v for v in S.verdicts(tables, problems, 4, 0.03, seed_inference="t") if v["metric"] == "accuracy")
    two = next(v for v in S.verdicts(tables, problems, 4, 0.03) if v["metric"] == "accuracy")
    assert t["se"] == pytest.approx(0.0) and t["outcome"] == "equivalent"  # the t path drops the problems' variance
    assert two["inference"] == "two-stage" and two["se"] == pytest.approx(noise.std(ddof=1) / np.sqrt(40), rel=0.2)
    assert two["outcome"] == "not_resolved"
    # the draws by brute force: each draw's seeds, then its problem weights
    d = [rng.normal(0, 1, 5) + k for k in range(3)]
    w = rng.poisson(1.0, (6, 5)).astype(float) + 0.5
    got = S.two_stage(d, w, np.random.default_rng(7))
    pick = np.random.default_rng(7).integers(0, 3, size=(6, 3))
    want = [np.mean([(w[b] @ d[j]) / w[b].sum() for j in pick[b]]) for b in range(6)]
    assert got == pytest.approx(want)


def test_curves_t_interval_over_seeds():
    rows = S.curves(_tables([0.1, 0.2, 0.3]), [0, 1, 2])
    r = next(r for r in rows if r["name"] == "prm_min")
    per = r["accuracy_per_seed"]
    assert r["accuracy"] == pytest.approx(np.mean(per))
    from scipy.stats import t

    h = t.ppf(0.975, 2) * np.std(per, ddof=1) / np.sqrt(3)
    assert (r["accuracy_ci_low"], r["accuracy_ci_high"]) == pytest.approx((np.mean(per) - h, np.mean(per) + h))


def test_config_verdict_n_and_forms():
    assert Config(pool_size=256, ns=(1, 4, 16, 64, 256)).n_verdict == 64  # the largest N with pool >= 4N
    assert Config(pool_size=8, ns=(1, 2, 4, 8)).n_verdict == 2
    with pytest.raises(ValueError, match="ppo_forms"):
        Config(ppo_forms=("success", "nope"))
    with pytest.raises(ValueError, match="budget_n"):
        Config(budget_n=3, budget_solutions=(10,))
    with pytest.raises(ValueError, match="seeds"):
        Config(seeds=(0, 0))


def test_subpool_spread_and_sub_selector_names():
    from pipeline.stages.prm.stage import spread, sub_selectors, subpool

    pool = [(p, j) for p in range(3) for j in range(5)]  # problem-major, 5 samples each
    assert subpool(pool, 3, 5, 2) == [(0, 0), (0, 1), (1, 0), (1, 1), (2, 0), (2, 1)]
    assert spread(10, 20) == list(range(10)) and spread(10, 3) == [0, 4, 9] and len(set(spread(100, 7))) == 7
    assert sub_selectors("prm_mc") == [("prm_min_mc", "prm_min"), ("prm_vote_mc", "prm_min")]
    assert sub_selectors("prm_nolik") == [("prm_min_nolik", "prm_min"), ("prm_vote_nolik", "prm_min")]
    assert sub_selectors("orm_lik") == [("orm_lik", "orm"), ("orm_min_lik", "orm_min"), ("orm_vote_lik", "orm"),
                                        ("orm_min_vote_lik", "orm_min")]


def _vote_brute(answers, w, correct, n):
    """Weighted vote over every n-subset by enumeration: the answer of largest summed weight (ties: each tied
    answer equally likely), then its highest-weighted response (ties: their mean)."""
    out = []
    for c in itertools.combinations(range(len(answers)), n):
        c = [i for i in c if answers[i] is not None and np.isfinite(w[i])]
        if not c:
            out.append(0.0)
            continue
        tot = {}
        for i in c:
            tot[answers[i]] = tot.get(answers[i], 0.0) + w[i]
        best = max(tot.values())
        vals = []
        for a in [a for a, t in tot.items() if np.isclose(t, best)]:
            mine = [i for i in c if answers[i] == a]
            top = max(w[i] for i in mine)
            vals.append(np.mean([correct[i] for i in mine if w[i] == top]))
        out.append(float(np.mean(vals)))
    return float(np.mean(out))


def test_weighted_vote_matches_enumeration_and_pools_repeated_answers():
    from pipeline.stages.prm.labels import weighted_vote_estimate

    rng = np.random.default_rng(3)
    for trial in range(4):
        N, n = 7, 3 + trial % 3
        answers = [None if x == 3 else int(x) for x in rng.integers(0, 4, N)]
        w = rng.uniform(0, 1, N)
        w[0] = -np.inf  # no final answer: no vote
        correct = (np.array([a == 1 for a in answers])).astype(float)
        acc, _ = weighted_vote_estimate(answers, w, correct, correct, n, 4000, np.random.default_rng(trial))
        assert acc == pytest.approx(_vote_brute(answers, w, correct, n), abs=0.03)
    # one right answer written 3 times at 0.4 each beats 3 distinct wrong answers at 0.6: best-of-n picks a wrong one
    answers, w = [7, 7, 7, 1, 2, 3], np.array([0.4, 0.4, 0.4, 0.6, 0.6, 0.6])
    correct = np.array([1, 1, 1, 0, 0, 0], dtype=float)
    assert weighted_vote_estimate(answers, w, correct, correct, 6, 3, np.random.default_rng(0))[0] == 1.0
    t = S.bon_table({"v": w[None], "random": None}, {"accuracy": correct[None], "process_correct": correct[None]},
                    [answers], [6], 3, 0, vote=["v"])
    assert t["v"][6]["accuracy"][0] == 1.0 and t["random"][6]["accuracy"][0] == pytest.approx(0.5)


def test_budget_summary_means_over_seeds():
    rows = [{"name": "prm", "n_solutions": 10, "n_labels": 30, "n": 4, "n_problems": 2, "accuracy": a,
             "process_correct": a / 2} for a in (0.2, 0.4, 0.6)]
    (r,) = S.budget_summary(rows)
    assert r["n_seeds"] == 3 and r["accuracy"] == pytest.approx(0.4) and r["accuracy_ci_low"] < 0.4
    assert r["accuracy_per_seed"] == [0.2, 0.4, 0.6] and r["process_correct"] == pytest.approx(0.2)
