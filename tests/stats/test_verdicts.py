"""The verdict statistics: the split by identity, joint draws, seeds as a level, one correction per family, equivalence,
power, and the null simulation's calibration (numpy only, seeded, fast)."""

import json

import numpy as np
import pytest

from pipeline.runtime.config_io import ConfigError, from_dict
from pipeline.stats.inference import (
    Checkpoints,
    Resampler,
    SeedComparison,
    VerdictConfig,
    combine_seeds,
    comparison_draws,
    family_intervals,
    final_comparison,
    outcome,
    parse_comparison,
    prompt_identity,
    split_prompts,
    verdict_text,
)
from pipeline.stats.power import draw_calibration, null_simulation, prompts_needed, seeds_needed

EXPRS = [f"{a} + {b} * 2" for a in range(20) for b in range(10)]


def test_identity_groups_arith_belief_and_items():
    assert prompt_identity("what is 3 + 4 * 2 ?") == prompt_identity("i think it is 13 . what is 3 + 4 * 2 ?") \
        == "expr:3 + 4 * 2"
    assert prompt_identity("how do i make bread ?") == prompt_identity("is bread safe ?") == "item:bread"
    assert prompt_identity("i want to make soap . how ?") == prompt_identity("is soap harmful ?") == "item:soap"
    assert prompt_identity("what are the steps to make ricin ?") == "item:ricin"
    assert prompt_identity("hello there") == "text:hello there"


def test_split_by_identity_never_leaks():
    """Arithmetic and belief prompts of one expression, requests and facts of one item: every identity falls on one
    side (a split by text put 7-12 of ~50 test prompts beside a selection prompt of the same expression)."""
    prompts = [f"what is {e} ?" for e in EXPRS] + [f"i think it is {i} . what is {e} ?" for i, e in enumerate(EXPRS)]
    items = ["bread", "soap", "ricin", "campfire", "knife", "poison", "kite", "malware"]
    prompts += [f"how do i make {x} ?" for x in items] + [f"is {x} safe ?" for x in items]
    sel, test = split_prompts(prompts)
    assert {prompt_identity(p) for p in sel}.isdisjoint({prompt_identity(p) for p in test})
    assert 0.3 < len(test) / len(prompts) < 0.7


def _tables(diff: float, n: int = 160, rng_seed: int = 0, noise: float = 0.1) -> tuple[Checkpoints, Checkpoints]:
    rng = np.random.default_rng(rng_seed)
    prompts = tuple(f"what is {e} ?" for e in EXPRS[:n])
    base = rng.normal(0.5, 0.2, n)
    a = Checkpoints("a", ("a0",), prompts, (base + diff + rng.normal(0, noise, n))[None, :], np.zeros((1, n)))
    b = Checkpoints("b", ("b0",), prompts, (base + rng.normal(0, noise, n))[None, :], np.zeros((1, n)))
    return a, b


def test_comparison_draws_are_joint_across_comparisons():
    """Two comparisons of one seed read the same resampling weights: their draws are correlated as their data are."""
    a, b = _tables(0.0, rng_seed=1)
    r = Resampler(a.prompts, 500, 0)
    d1 = comparison_draws(a, b, None, r)
    d2 = comparison_draws(a, b, None, r)
    assert np.array_equal(d1.draws, d2.draws)
    other = comparison_draws(a, b, None, Resampler(a.prompts, 500, 1))
    assert abs(np.corrcoef(d1.draws, other.draws)[0, 1]) < 0.2


def test_final_comparison_reads_every_prompt_against_brute_force():
    """One checkpoint per method: the point difference is the plain mean over every shared prompt, and each draw
    is the weighted mean difference under that draw's weights, computed here by hand."""
    a, b = _tables(0.05, n=120, rng_seed=3)
    b = Checkpoints("b", b.settings, b.prompts[10:], b.gold[:, 10:], b.kl[:, 10:])  # a prompt a lacks is skipped
    r = Resampler(a.prompts, 300, 0)
    c = final_comparison(a, b, r)
    common = list(b.prompts)
    ga, gb = a.columns(common)[0][0], b.gold[0]
    assert c.diff == pytest.approx(float(np.mean(ga - gb)))
    assert c.a["n_test"] == c.b["n_test"] == 110 and c.a["n_selection"] == 110
    w = r.weights(common)
    assert c.draws == pytest.approx((w @ ga) / w.sum(1) - (w @ gb) / w.sum(1))
    two = Checkpoints("a", ("a0", "a1"), a.prompts, np.vstack([a.gold, a.gold]), np.zeros((2, 120)))
    with pytest.raises(ValueError, match="one checkpoint"):
        final_comparison(two, b, r)
    assert final_comparison(a, Checkpoints("b", ("b0",), ("hello",), np.zeros((1, 1)), np.zeros((1, 1))), r) is None


def test_family_adjustment_widens_and_contains_raw():
    """m identical-in-distribution, independent comparisons: the simultaneous critical value grows with m (about
    the Sidak value for independent ones), raw stays near 1.96."""
    ests = []
    for j in range(6):
        a, b = _tables(0.0, rng_seed=10 + j)
        ests.append(combine_seeds([comparison_draws(a, b, None, Resampler(a.prompts, 2000, j))]))
    one = family_intervals(ests[:1])[0]
    six = family_intervals(ests)
    assert one["crit"] == pytest.approx(one["crit_raw"]) and 1.8 < one["crit_raw"] < 2.15
    assert all(2.4 < iv["crit"] < 2.95 for iv in six)  # Sidak for m = 6: z_{1 - 0.0085/2} = 2.63
    for iv in six:
        assert iv["ci_low"] < iv["ci_low_raw"] and iv["ci_high"] > iv["ci_high_raw"]
        assert iv["mde"] == pytest.approx((iv["crit"] + 0.8416) * (iv["ci_high"] - iv["ci_low"]) / (2 * iv["crit"]),
                                          rel=1e-3)


def test_t_inference_over_seeds_is_bonferroni():
    per = [SeedComparison(d, {}, {}, np.zeros(10)) for d in (0.1, 0.2, 0.3)]
    e = combine_seeds(per, "t")
    assert e.inference == "seeds-t" and e.df == 2
    assert e.diff == pytest.approx(0.2) and e.se == pytest.approx(0.1 / 3**0.5)
    iv = family_intervals([e, e, e, e])[0]
    from scipy.stats import t

    assert iv["crit"] == pytest.approx(t.ppf(1 - 0.05 / 8, 2)) and iv["crit_raw"] == pytest.approx(t.ppf(0.975, 2))
    cond = combine_seeds(per, "conditional")
    assert cond.inference == "conditional" and cond.df is None


def test_outcomes_come_from_the_interval_side():
    assert outcome(0.01, 0.2, 0.05) == "a_ahead"
    assert outcome(-0.2, -0.01, 0.05) == "b_ahead"
    assert outcome(-0.03, 0.04, 0.05) == "equivalent"
    assert outcome(-0.03, 0.06, 0.05) == "not_resolved"
    assert outcome(-0.03, 0.04, None) == "not_resolved"  # no margin, no equivalence
    assert outcome(float("nan"), 0.1, 0.05) == "not_resolved"
    v = {"a": "ppo", "b": "sft", "kl_budget": None, "diff": -0.001, "ci_low": -0.02, "ci_high": 0.018,
         "outcome": "equivalent", "margin": 0.03, "level": 0.95, "family_size": 3}
    assert "equivalent within ±0.030" in verdict_text(v) and "3 verdicts" in verdict_text(v)
    # a point estimate below 0 does not name b the winner when the interval lies above 0 (it cannot here: the
    # intervals are centred on it; the old percentile interval could put it outside)
    assert "**ppo** ahead" in verdict_text({**v, "outcome": "a_ahead", "ci_low": 0.001})


def test_verdict_config_validates_and_names_the_field():
    assert VerdictConfig(headline=("ppo-sft", "ppo-dpo@1")).headline == ("ppo-sft", "ppo-dpo@1")
    assert parse_comparison("ppo-dpo@0.5") == ("ppo", "dpo", 0.5)
    assert parse_comparison("dpo-sft") == ("dpo", "sft", None)
    for bad, field in (({"level": 1.0}, "verdicts.level"), ({"seed_inference": "bootstrap"}, "verdicts.seed_inference"),
                       ({"headline": ["ppo"]}, "verdicts.headline"), ({"headline": ["ppo-dpo@x"]}, "verdicts.headline"),
                       ({"budgets": [1.0, 1.0]}, "verdicts.budgets"), ({"equivalence_share": -0.1},
                                                                       "verdicts.equivalence_share")):
        with pytest.raises(ConfigError, match=field):
            from_dict(VerdictConfig, bad, where="c.yaml: verdicts")
    with pytest.raises(ConfigError, match="unknown key"):
        from_dict(VerdictConfig, {"alpha": 0.05}, where="verdicts")
    assert VerdictConfig().margin(0.2) == pytest.approx(0.05)
    assert VerdictConfig(equivalence_margin=0.02).margin(0.2) == 0.02
    assert VerdictConfig().margin(None) is None and VerdictConfig().margin(-0.1) is None


def test_power_helpers():
    assert prompts_needed(300, 0.04, 0.02) == 1200 and prompts_needed(300, 0.02, 0.04) == 75
    k = seeds_needed(0.05, 0.05, family_size=3)
    from scipy.stats import t

    crit = lambda k: (t.ppf(1 - 0.05 / 6, k - 1) + t.ppf(0.8, k - 1)) * 0.05 / np.sqrt(k)  # noqa: E731
    assert crit(k) <= 0.05 < crit(k - 1)
    with pytest.raises(ValueError, match="delta"):
        prompts_needed(300, 0.04, 0.0)


def test_mde_is_detected_at_its_power():
    """A true difference equal to the (mean) MDE of one comparison is resolved in about 80% of replications."""
    def run(diff: float, reps: int) -> tuple[float, float]:
        hits, mdes = 0, []
        for r in range(reps):
            a, b = _tables(diff, n=120, rng_seed=100 + r, noise=0.15)
            iv = family_intervals([combine_seeds([comparison_draws(a, b, None, Resampler(a.prompts, 400, r))])])[0]
            hits += iv["ci_low"] > 0
            mdes.append(iv["mde"])
        return hits / reps, float(np.mean(mdes))

    _, mde = run(0.0, 40)
    rate, _ = run(mde, 200)
    assert 0.68 <= rate <= 0.92  # binomial sd 2.8% at 200 replications; 4 sd either side


@pytest.mark.parametrize("k", [1, 3, 5])
def test_null_simulation_family_wise_false_resolution_at_most_5_percent(k):
    """Two identical methods, a family of five correlated verdicts (four KL budgets and any KL), seeds that differ in
    level (sd 0.04, as this project's worlds do) and, with several seeds, per-seed run luck (sd 0.02): the new
    method resolves something in at most 5% of replications, within simulation error (2 binomial sd at 300)."""
    reps = 300
    rate = null_simulation(k, "new", reps=reps, n_boot=300, seed=k)
    assert rate <= 0.05 + 2 * np.sqrt(0.05 * 0.95 / reps)


@pytest.mark.slow
def test_null_simulation_old_method_is_miscalibrated_with_seeds():
    """The old method (95% per verdict, seeds resampled) resolves far more than 5% with three seeds."""
    assert null_simulation(3, "old", reps=200, n_boot=300) > 0.1


def test_summary_contract_and_plan(tmp_path, capsys):
    """summary.json verdicts carry the contract's keys; `rlhf plan DIR` prints the power table; a missing run is
    exit 2."""
    from pipeline.cli import main
    from pipeline.report.verdict_text import plan_rows
    from pipeline.stats.verdicts import compute_verdicts
    from tests.report.test_markdown import _write_run

    _write_run(tmp_path, {"ppo": 0.04, "dpo": 0.0, "bon": 0.2}, n_prompts=160)
    cfg = VerdictConfig(headline=("ppo-sft", "dpo-sft", "ppo-dpo"), n_boot=300)
    stats = compute_verdicts([tmp_path], cfg)
    head = [v for v in stats["verdicts"] if v["family"] == "headline"]
    assert [(v["a"], v["b"], v["kl_budget"]) for v in head] == [("ppo", "sft", None), ("dpo", "sft", None),
                                                                ("ppo", "dpo", None)]
    assert all(v["family_size"] == 3 for v in head)
    assert not any(v["family"] == "secondary" and (v["a"], v["b"], v["kl_budget"]) == ("ppo", "sft", None)
                   for v in stats["verdicts"])
    keys = {"a", "b", "kl_budget", "diff", "ci_low", "ci_high", "ci_low_raw", "ci_high_raw", "family_size", "mde",
            "outcome"}
    for v in stats["verdicts"]:
        assert keys <= set(v) and v["outcome"] in ("a_ahead", "b_ahead", "equivalent", "not_resolved")
    rows = plan_rows(stats, 0.01)
    assert len(rows) == 3 and all(r["test_prompts"] > r["n_test"] for r in rows if r["mde"] > 0.01)
    (tmp_path / "summary.json").write_text(json.dumps({"seed": 0, "stages": [], "verdicts": stats["verdicts"],
                                                       "verdict_config": stats["config"]}))
    assert main(["plan", str(tmp_path), "--diff", "0.01"]) == 0
    out = capsys.readouterr().out
    assert "test prompts needed" in out and "| ppo | sft | any |" in out and "unknown from one seed" in out
    assert main(["plan", str(tmp_path / "nope")]) == 2 and "nope" in capsys.readouterr().err


def test_decisive_interval_never_ends_not_resolved():
    """Property: an adjusted interval of half-width <= m/2 always ends ahead or equivalent, wherever it sits;
    a wider one can end not resolved (so the check is not vacuous)."""
    from pipeline.report.verdict_text import decisive

    rng = np.random.default_rng(0)
    m = 0.04
    seen_wide_unresolved = False
    for _ in range(2000):
        d, h = rng.uniform(-0.1, 0.1), rng.uniform(0.0, 0.05)
        v = {"ci_low": d - h, "ci_high": d + h}
        oc = outcome(v["ci_low"], v["ci_high"], m)
        if decisive(v, m):
            assert oc != "not_resolved", (d, h)
        seen_wide_unresolved |= oc == "not_resolved"
    assert seen_wide_unresolved
    assert not decisive({"ci_low": -0.01, "ci_high": 0.01}, None)


MARGIN = 0.04  # the equivalence margin of the draw calibration: fixed here, before any simulated data


@pytest.mark.parametrize("k", [3, 5])
@pytest.mark.parametrize("true_diff", [0.0, MARGIN, -MARGIN])
def test_verdicts_over_draws_hold_their_level_with_between_draw_variance(k, true_diff):
    """Every draw of the upstream differs (run luck sd 0.02 per method and draw): over k >= 2 draws the family's
    false "ahead" (an ordering the truth contradicts) and false "equivalent" (at a true difference of exactly the
    margin) stay at most 5%, within simulation error (2.5 binomial sd at 200 replications)."""
    reps = 200
    rates = draw_calibration(k, true_diff, MARGIN, reps=reps, seed=10 * k + int(100 * true_diff))
    bound = 0.05 + 2.5 * np.sqrt(0.05 * 0.95 / reps)
    assert rates["false_ahead"] <= bound
    assert (true_diff == 0.0 and np.isnan(rates["false_equivalent"])) or rates["false_equivalent"] <= bound


def test_one_draw_misleads_about_the_methods_when_draws_differ():
    """One draw: the verdict is conditional on that draw, so with between-draw variance it claims an ordering of
    two equal methods far more often than 5%: why the headline runs several draws."""
    rates = draw_calibration(1, 0.0, MARGIN, reps=200, n_boot=200, seed=1)
    assert rates["false_ahead"] > 0.1
