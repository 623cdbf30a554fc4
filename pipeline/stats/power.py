"""Power and calibration of the verdicts (:mod:`pipeline.stats.inference`): how many test prompts or seeds would
resolve a difference of a given size (``prompts_needed``, ``seeds_needed``, read by ``rlhf plan`` and the report's
power section), and the null simulation (``null_simulation``) that measures the family-wise false-resolution rate of
the family-wise machinery against a simpler, uncorrected ``paired_bootstrap`` (one 95% percentile interval per verdict,
seeds resampled with replacement), kept here for that comparison only; and ``draw_calibration``, the error rates of
verdicts read as claims about the methods when every draw of the upstream differs (true differences of 0 and of
the margin, one draw or several).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from pipeline.stats.inference import (
    RESOLVE_ATOL,
    Checkpoints,
    Resampler,
    combine_seeds,
    comparison_draws,
    family_intervals,
    outcome,
    select_checkpoints,
    split_and_choose,
)
from pipeline.stats.intervals import quantile_t


def _resampled_means(values: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Per draw and checkpoint the mean over resampled prompts. values (C, P), counts (B, P) -> (B, C)."""
    return counts @ values.T / counts.sum(1, keepdims=True)


def paired_bootstrap(a: Sequence[Checkpoints], b: Sequence[Checkpoints], kl_budget: float | None,
                     n_boot: int = 2000, seed: int = 0, test_fraction: float = 0.5, level: float = 0.95
                     ) -> dict[str, Any] | None:
    """Difference in test gold, method a minus method b, each at its checkpoint chosen on the selection
    prompts within ``kl_budget``, averaged over seeds (``a[s]``, ``b[s]``: seed s). Point estimate on the
    full sets; interval: percentile of ``n_boot`` paired draws that resample seeds (when several) and,
    within each drawn seed, the selection and test prompts common to a and b, redoing the selection in
    every draw (draws where a method has no checkpoint within the budget are dropped; ``valid_draws``
    says how many were kept). ``resolved``: the interval excludes zero (by more than ``RESOLVE_ATOL``).
    None when the point estimate has no checkpoint within the budget for a or b, or no common selection or test
    prompts."""
    if len(a) != len(b) or not a:
        raise ValueError(f"paired_bootstrap needs one Checkpoints per seed for both methods, got {len(a)} and {len(b)}")
    if n_boot < 1 or not 0.0 < level < 1.0:
        raise ValueError("paired_bootstrap: n_boot must be >= 1 and level in (0, 1)")
    rng = np.random.default_rng(seed)
    per_seed = []
    for ca, cb in zip(a, b):
        chosen = split_and_choose(ca, cb, kl_budget, test_fraction)
        if chosen is None:
            return None
        sel, test, ra, rb = chosen
        per_seed.append((ca.columns(sel), ca.columns(test), cb.columns(sel), cb.columns(test), ra, rb))
    S = len(per_seed)

    def seed_diffs() -> np.ndarray:
        """One fresh prompt resample per seed and draw: the difference per draw and seed, (B, S)."""
        out = np.empty((n_boot, S))
        for s, ((ga_s, ka_s), (ga_t, _), (gb_s, kb_s), (gb_t, _), _, _) in enumerate(per_seed):
            n_sel, n_test = ga_s.shape[1], ga_t.shape[1]
            c_sel = rng.multinomial(n_sel, np.full(n_sel, 1.0 / n_sel), size=n_boot)
            c_test = rng.multinomial(n_test, np.full(n_test, 1.0 / n_test), size=n_boot)
            ia = select_checkpoints(_resampled_means(ga_s, c_sel), _resampled_means(ka_s, c_sel), kl_budget)
            ib = select_checkpoints(_resampled_means(gb_s, c_sel), _resampled_means(kb_s, c_sel), kl_budget)
            ta, tb = _resampled_means(ga_t, c_test), _resampled_means(gb_t, c_test)
            rows = np.arange(n_boot)
            d = ta[rows, np.maximum(ia, 0)] - tb[rows, np.maximum(ib, 0)]
            out[:, s] = np.where((ia >= 0) & (ib >= 0), d, np.nan)
        return out

    if S == 1:
        draws = seed_diffs()[:, 0]
    else:  # each of the S slots of a draw picks a seed with replacement and gets its own prompt resample
        draws = np.mean([seed_diffs()[np.arange(n_boot), rng.integers(S, size=n_boot)] for _ in range(S)], axis=0)
    valid = draws[np.isfinite(draws)]
    lo, hi = np.quantile(valid, [(1 - level) / 2, (1 + level) / 2]) if len(valid) else (np.nan, np.nan)
    ras, rbs = [r[4] for r in per_seed], [r[5] for r in per_seed]
    return {"a": a[0].method, "b": b[0].method, "kl_budget": kl_budget,
            "diff": float(np.mean([ra["gold"] - rb["gold"] for ra, rb in zip(ras, rbs)])),
            "ci_low": float(lo), "ci_high": float(hi),
            "resolved": bool(len(valid) and (lo > RESOLVE_ATOL or hi < -RESOLVE_ATOL)),
            "level": level, "n_seeds": S, "n_selection": sum(r["n_selection"] for r in ras),
            "n_test": sum(r["n_test"] for r in ras), "valid_draws": len(valid), "n_boot": n_boot,
            "a_gold": float(np.mean([r["gold"] for r in ras])), "b_gold": float(np.mean([r["gold"] for r in rbs])),
            "a_kl": float(np.mean([r["kl"] for r in ras])), "b_kl": float(np.mean([r["kl"] for r in rbs])),
            "a_settings": [r["setting"] for r in ras], "b_settings": [r["setting"] for r in rbs]}


def prompts_needed(n_test: int, mde: float, delta: float) -> int:
    """Test prompts that would give minimum detectable difference ``delta``, by the square-root law from the run's
    own ``mde`` at ``n_test`` test prompts: n' = ceil(n_test (mde / delta)^2)."""
    if not delta > 0 or not np.isfinite(mde) or n_test < 1:
        raise ValueError("prompts_needed: delta must be > 0, mde finite and n_test >= 1")
    return int(np.ceil(n_test * (mde / delta) ** 2))


def seeds_needed(sd_seed: float, delta: float, family_size: int = 1, level: float = 0.95, power: float = 0.8,
                 max_seeds: int = 1000) -> int | None:
    """The fewest seeds k >= 2 whose t inference detects ``delta``: (t_{k-1, 1 - alpha/(2m)} + t_{k-1, power})
    sd_seed / sqrt(k) <= delta, with sd_seed the standard deviation of the per-seed differences; None past
    ``max_seeds``."""
    if not delta > 0 or not np.isfinite(sd_seed):
        raise ValueError("seeds_needed: delta must be > 0 and sd_seed finite")
    alpha = 1 - level
    for k in range(2, max_seeds + 1):
        if (quantile_t(1 - alpha / (2 * family_size), k - 1)
                + quantile_t(power, k - 1)) * sd_seed / np.sqrt(k) <= delta:
            return k
    return None


FAMILY_BUDGETS: tuple[float | None, ...] = (0.5, 1.0, 2.0, 4.0, None)  # the simulated family: 4 KL budgets, any KL


def simulated_draws(rng: np.random.Generator, n_draws: int, prompts: tuple[str, ...], n_checkpoints: int,
                    seed_sd: float, run_sd: float, true_diff: float = 0.0
                    ) -> tuple[list[Checkpoints], list[Checkpoints]]:
    """Methods a and b on ``n_draws`` draws of the upstream (the model of ``null_simulation``): per draw s, prompt p,
    method m, checkpoint c, gold = 0.5 + u_s + v_p + r_{m,s} + e_{m,c,p} + 0.01 c (+ ``true_diff`` for a), with
    u_s ~ N(0, seed_sd^2) shared by both methods, v_p ~ N(0, 0.15^2) shared by every draw, r_{m,s} ~ N(0,
    run_sd^2) the luck of a method's run on a draw (between-draw variance of the difference: 2 run_sd^2), e ~
    N(0, 0.1^2); KL of checkpoint c is |c + N(0, 0.5^2)| per prompt."""
    n_prompts = len(prompts)
    settings = tuple(f"c{c}" for c in range(n_checkpoints))
    a_s, b_s = [], []
    v = rng.normal(0, 0.15, n_prompts)
    for _ in range(n_draws):
        u = rng.normal(0, seed_sd)
        kl = np.arange(n_checkpoints)[:, None] + rng.normal(0, 0.5, (n_checkpoints, n_prompts))
        trend = 0.01 * np.arange(n_checkpoints)[:, None]
        tabs = []
        for name in ("a", "b"):
            run = rng.normal(0, run_sd) if run_sd > 0 else 0.0
            g = 0.5 + u + v[None, :] + run + trend + rng.normal(0, 0.1, (n_checkpoints, n_prompts))
            if name == "a" and true_diff:
                g = g + true_diff
            tabs.append(Checkpoints(name, settings, prompts, g, np.abs(kl)))
        a_s.append(tabs[0])
        b_s.append(tabs[1])
    return a_s, b_s


def family_outcomes(a_s: Sequence[Checkpoints], b_s: Sequence[Checkpoints], prompts: tuple[str, ...], n_boot: int,
                    rep: int, margin: float | None, level: float = 0.95) -> list[str]:
    """The outcome of every verdict of the family (``FAMILY_BUDGETS``) of a against b over the draws: one draw
    conditional on it (prompts resampled), several with t over the draws (k - 1 df), Bonferroni over the family."""
    k = len(a_s)
    # t inference over draws reads no bootstrap draws: a few keep comparison_draws' contract at little cost
    samplers = [Resampler(prompts, n_boot if k == 1 else 20, rep * 1000 + s) for s in range(k)]
    ests = []
    for kb in FAMILY_BUDGETS:
        per = [comparison_draws(a, b, kb, samplers[s]) for s, (a, b) in enumerate(zip(a_s, b_s))]
        if all(p is not None for p in per):
            ests.append(combine_seeds(per, "t"))  # type: ignore[arg-type]
    return [outcome(iv["ci_low"], iv["ci_high"], margin) for iv in family_intervals(ests, level)]


def draw_calibration(n_draws: int, true_diff: float, margin: float, reps: int = 300, n_prompts: int = 120,
                     n_checkpoints: int = 4, seed_sd: float = 0.04, run_sd: float = 0.02, n_boot: int = 300,
                     seed: int = 0, level: float = 0.95) -> dict[str, float]:
    """Family-wise error rates of the verdicts read as claims about the methods, with between-draw variance in
    every draw (``simulated_draws``; ``run_sd`` also with one draw, unlike ``null_simulation``), a true
    difference a - b of ``true_diff`` and equivalence margin ``margin`` fixed before the data:

    * ``false_ahead``: the share of ``reps`` in which any verdict of the family claims an ordering the truth
      contradicts (``a_ahead`` when true_diff <= 0, ``b_ahead`` when true_diff >= 0);
    * ``false_equivalent``: the share in which any verdict claims ``equivalent`` although |true_diff| >= margin
      (NaN when |true_diff| < margin, where equivalence is true).

    One draw: the inference is conditional on the draw, so its rates say how often a one-draw verdict misleads
    about the methods; several: t over the draws, which carries the between-draw variance."""
    rng = np.random.default_rng(seed)
    prompts = tuple(f"what is {i} + {i % 9} * 2 ?" for i in range(n_prompts))
    wrong = {"a_ahead"} if true_diff < 0 else {"b_ahead"} if true_diff > 0 else {"a_ahead", "b_ahead"}
    ahead = equivalent = 0
    for r in range(reps):
        a_s, b_s = simulated_draws(rng, n_draws, prompts, n_checkpoints, seed_sd, run_sd, true_diff)
        ocs = family_outcomes(a_s, b_s, prompts, n_boot, r, margin, level)
        ahead += any(oc in wrong for oc in ocs)
        equivalent += "equivalent" in ocs
    return {"false_ahead": ahead / reps,
            "false_equivalent": equivalent / reps if abs(true_diff) >= margin else float("nan")}


def null_simulation(n_seeds: int, method: str, reps: int = 400, n_prompts: int = 120, n_checkpoints: int = 4,
                    seed_sd: float = 0.04, run_sd: float = 0.02, n_boot: int = 400, seed: int = 0,
                    level: float = 0.95) -> float:
    """Family-wise false-resolution rate of two identical methods: the share of ``reps`` replications in which any
    verdict of the family (each KL budget of (0.5, 1, 2, 4) and any KL: m = 5 correlated verdicts) is resolved
    (a_ahead or b_ahead). Per seed s, prompt p, method m, checkpoint c:
    gold = 0.5 + u_s + v_p + r_{m,s} + e_{m,c,p} with u_s ~ N(0, seed_sd^2) (seeds differ in level, shared by both
    methods), v_p ~ N(0, 0.15^2) (prompt difficulty), r_{m,s} ~ N(0, run_sd^2) (each method's run on seed s is
    luckier or not: heterogeneous seeds; 0 with one seed, where the claim is conditional on the runs),
    e ~ N(0, 0.2^2 / 4) (four samples of noise 0.2); KL of checkpoint c is c + N(0, 0.5^2) per prompt, and the
    checkpoints' true gold rises by 0.01 per checkpoint for both. ``method``: "old" (``paired_bootstrap`` per
    verdict, 95% each, seeds resampled) or "new" (``comparison_draws`` + ``combine_seeds`` + ``family_intervals``).
    """
    if method not in ("old", "new"):
        raise ValueError(f"method must be 'old' or 'new', got {method!r}")
    rng = np.random.default_rng(seed)
    prompts = tuple(f"what is {i} + {i % 9} * 2 ?" for i in range(n_prompts))
    false = 0
    for r in range(reps):
        a_s, b_s = simulated_draws(rng, n_seeds, prompts, n_checkpoints, seed_sd, run_sd if n_seeds > 1 else 0.0)
        if method == "old":
            vs = [paired_bootstrap(a_s, b_s, kb, n_boot=n_boot, seed=r, level=level) for kb in FAMILY_BUDGETS]
            hit = any(x is not None and x["resolved"] for x in vs)
        else:
            hit = any(oc != "not_resolved" for oc in family_outcomes(a_s, b_s, prompts, n_boot, r, None, level))
        false += bool(hit)
    return false / reps
