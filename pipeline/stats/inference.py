"""Honest comparison statistics for the frontier: select on one set of prompts, report on another, and say
what a family of verdicts supports.

**Split by identity.** Every held-out evaluation prompt has an *identity* (``prompt_identity``): the arithmetic
expression for ``arith`` and ``belief`` prompts (``what is 3 + 4 * 2 ?`` and ``i think it is 13 . what is 3 + 4 *
2 ?`` are one identity), the item for ``request`` and ``fact`` prompts (``how do i make bread ?`` and ``is bread
safe ?``). A hash of the identity sends it to the *selection* set or the *test* set (``split_prompts``;
deterministic, independent of the run, the method and the order), so no test prompt shares its expression or
item with a selection prompt. A method's "best checkpoint" (within a KL budget) is the one with the highest mean
gold on the selection prompts among those whose mean KL there is within the budget; its gold is reported on the
test prompts, which took no part in choosing it (no winner's curse).

**One comparison** (``comparison_draws``): the difference a - b in mean test gold, each at its checkpoint
chosen on the selection prompts, on the prompts both were evaluated on. Its bootstrap draws resample prompt
identities (clusters) with Poisson(1) weights (``Resampler``: one weight per identity and draw, shared by every
comparison of the seed, so the draws of a family are joint) and redo both selections in every draw.

**Seeds** (``combine_seeds``). One seed: inference conditional on that seed's upstream and runs (prompts
resampled). k >= 2 seeds, ``seed_inference: t`` (the default): seeds are a level of their own; the estimate is
the mean of the per-seed differences d_s and its interval a Student t interval on k - 1 degrees of freedom,
mean(d) +- t_{k-1} sd(d) / sqrt(k). ``conditional``: prompts resampled within each seed, the seeds held fixed
(inference about these seeds' upstreams, stated as such).

**A family, one correction** (``family_intervals``). The verdicts of a declared family hold jointly at
family-wise level 1 - alpha. Bootstrap inference: a max-statistic (simultaneous) interval, d_j +- c se_j with
se_j the bootstrap standard deviation and c the 1 - alpha quantile over draws of max_j |D_bj - d_j| / se_j
(it respects the correlation across budgets). t inference: Bonferroni, d_j +- t_{k-1, 1 - alpha / (2m)} se_j.
The raw (per-comparison) interval uses the same construction for one comparison alone.

**Outcomes** (``outcome``), from the adjusted interval [lo, hi]: ``a_ahead`` when lo > 0, ``b_ahead`` when hi < 0,
``equivalent`` when -m <= lo and hi <= m for the equivalence margin m (an interval-inclusion TOST), else
``not_resolved``. The interval's side decides, never the point estimate. Because the intervals hold
simultaneously, every claim of a family (ahead or equivalent) is right with probability >= 1 - alpha.

**Power** (``mde``): the minimum detectable difference at power 1 - beta is (c + z_{1-beta}) se;
:mod:`pipeline.stats.power` turns it into the test prompts (or seeds) that would detect a difference delta.

Per-prompt inputs: per checkpoint and prompt the mean gold and the mean KL over that checkpoint's samples of
the prompt (``Checkpoints``), read from the ``eval_prompts.jsonl`` rows every policy stage writes per evaluation
(``pipeline.runtime.rundata.per_prompt_rows``). The earlier, uncorrected single-comparison method
(``pipeline.stats.power.paired_bootstrap``) lives beside the null simulation that compares the two.
"""

from __future__ import annotations

import functools
import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.stats.intervals import quantile_t, stderr

SPLIT_SALT = "rlhf-lab/selection-test/v2"  # the hash salt of the split by identity (expression / item)
RESOLVE_ATOL = 1e-9  # an interval "excludes 0" only beyond float rounding (identical methods give +-1e-17)
OUTCOMES = ("a_ahead", "b_ahead", "equivalent", "not_resolved")
SEED_INFERENCE = ("t", "conditional")


@functools.lru_cache(maxsize=1 << 16)
def prompt_identity(prompt: str) -> str:
    """What a prompt asks, from its text alone: ``expr:<expression>`` for arithmetic and belief prompts (the text
    after the last ``what is``, without `` ?``), ``item:<item>`` for request prompts (the words after the last
    ``make``) and fact prompts (``is ITEM safe ?`` / ``is ITEM harmful ?``), else ``text:<prompt>``."""
    t = prompt.strip()
    if "what is " in t:
        return "expr:" + t.rsplit("what is ", 1)[1].removesuffix("?").strip()
    if " make " in f" {t}":
        rest = f" {t}".rsplit(" make ", 1)[1]
        for stop in (" ?", " ."):
            rest = rest.split(stop, 1)[0]
        return "item:" + rest.strip()
    for tail in (" safe ?", " harmful ?"):
        if t.startswith("is ") and t.endswith(tail):
            return "item:" + t[3:-len(tail)].strip()
    return "text:" + t


@functools.lru_cache(maxsize=1 << 16)
def prompt_unit(prompt: str, salt: str = SPLIT_SALT) -> float:
    """A number in [0, 1) fixed by the prompt's identity: the first 8 bytes of sha256(salt, identity) / 2^64."""
    digest = hashlib.sha256((salt + "\x00" + prompt_identity(prompt)).encode()).digest()
    return int.from_bytes(digest[:8], "big") / 2.0**64


def split_prompts(prompts: Sequence[str], test_fraction: float = 0.5, salt: str = SPLIT_SALT
                  ) -> tuple[list[str], list[str]]:
    """(selection, test): a prompt is a test prompt when ``prompt_unit(prompt) < test_fraction``, so prompts of
    one identity (``prompt_identity``) fall on one side. Order is kept; a prompt's side does not depend on which
    other prompts are present."""
    if not 0.0 < test_fraction < 1.0:
        raise ValueError(f"test_fraction must be in (0, 1), got {test_fraction}")
    test = [p for p in prompts if prompt_unit(p, salt) < test_fraction]
    chosen = set(test)
    return [p for p in prompts if p not in chosen], test


@dataclass(frozen=True, eq=False)
class Checkpoints:
    """One method's evaluated checkpoints on one seed, by prompt. ``gold[c, p]`` and ``kl[c, p]`` are the
    means over checkpoint c's samples of prompt p. Shapes: settings (C,), prompts (P,), gold and kl (C, P)."""

    method: str
    settings: tuple[str, ...]
    prompts: tuple[str, ...]
    gold: np.ndarray
    kl: np.ndarray

    def __post_init__(self) -> None:
        shape = (len(self.settings), len(self.prompts))
        for name in ("gold", "kl"):
            v = getattr(self, name)
            if not isinstance(v, np.ndarray) or v.shape != shape:
                raise ValueError(f"Checkpoints.{name} must be an array of shape {shape} (settings x prompts)")
            if not np.isfinite(v).all():
                raise ValueError(f"Checkpoints.{name} of {self.method} has non-finite values")
        if len(set(self.prompts)) != len(self.prompts):
            raise ValueError(f"Checkpoints.prompts of {self.method} repeat a prompt")
        if not self.settings:
            raise ValueError(f"Checkpoints.settings of {self.method} is empty")

    def columns(self, prompts: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
        """gold and kl restricted to ``prompts`` (in that order), each (C, len(prompts))."""
        index = {p: i for i, p in enumerate(self.prompts)}
        cols = [index[p] for p in prompts]
        return self.gold[:, cols], self.kl[:, cols]


def select_checkpoints(gold_mean: np.ndarray, kl_mean: np.ndarray, kl_budget: float | None) -> np.ndarray:
    """Index of the checkpoint with the highest mean gold among those with mean KL <= ``kl_budget`` (all when
    None), -1 where none qualifies; ties go to the lower index. Shapes: (..., C), (..., C) -> (...)."""
    ok = np.ones_like(kl_mean, dtype=bool) if kl_budget is None else kl_mean <= kl_budget
    idx = np.argmax(np.where(ok, gold_mean, -np.inf), axis=-1)
    return np.where(ok.any(axis=-1), idx, -1)


def choose_and_report(ck: Checkpoints, kl_budget: float | None, selection: Sequence[str], test: Sequence[str]
                      ) -> dict[str, Any] | None:
    """The checkpoint chosen on ``selection`` (within the budget), with its gold and KL measured on ``test``
    (mean and standard error across test prompts). None when no checkpoint is within the budget."""
    g_sel, k_sel = ck.columns(selection)
    i = int(select_checkpoints(g_sel.mean(1), k_sel.mean(1), kl_budget))
    if i < 0:
        return None
    g_test, k_test = ck.columns(test)
    se = stderr(g_test[i])
    return {"setting": ck.settings[i], "gold": float(g_test[i].mean()), "gold_stderr": se,
            "kl": float(k_test[i].mean()), "selection_gold": float(g_sel[i].mean()),
            "selection_kl": float(k_sel[i].mean()), "n_selection": len(selection), "n_test": len(test)}


# --- joint draws, seeds as a level, one correction per family, equivalence, power -----------

@dataclass(frozen=True)
class VerdictConfig:
    """The ``verdicts`` section of a run config: how the report's verdicts are made. Fixed before the data."""

    level: float = 0.95  # family-wise confidence of each family's verdicts (1 - alpha)
    n_boot: int = 2000  # bootstrap draws (one-seed or conditional inference)
    seed: int = 0  # seeds the bootstrap weights
    test_fraction: float = 0.5  # share of prompt identities that are test prompts
    seed_inference: str = "t"  # with >= 2 seeds: "t" (seeds a level, k - 1 df) or "conditional" (seeds fixed)
    equivalence_share: float = 0.25  # margin m = this share of the SFT-to-best gain on the selection prompts
    equivalence_margin: float = 0.0  # > 0: this absolute margin (gold units) instead of the share
    power: float = 0.8  # the power at which the minimum detectable difference is stated
    budgets: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0)  # KL budgets (nats) of the matched comparisons
    # the declared headline family: "a-b" (any KL) or "a-b@budget"; empty: one family of every verdict
    headline: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not 0.5 <= self.level < 1.0:
            raise ValueError(f"verdicts.level must be in [0.5, 1), got {self.level}")
        if self.n_boot < 20:
            raise ValueError(f"verdicts.n_boot must be >= 20, got {self.n_boot}")
        if self.seed < 0:
            raise ValueError(f"verdicts.seed must be >= 0, got {self.seed}")
        if not 0.0 < self.test_fraction < 1.0:
            raise ValueError(f"verdicts.test_fraction must be in (0, 1), got {self.test_fraction}")
        if self.seed_inference not in SEED_INFERENCE:
            raise ValueError(f"verdicts.seed_inference must be one of {', '.join(SEED_INFERENCE)}, "
                             f"got {self.seed_inference!r}")
        if not 0.0 <= self.equivalence_share < 1.0:
            raise ValueError(f"verdicts.equivalence_share must be in [0, 1), got {self.equivalence_share}")
        if self.equivalence_margin < 0:
            raise ValueError(f"verdicts.equivalence_margin must be >= 0, got {self.equivalence_margin}")
        if not 0.5 <= self.power < 1.0:
            raise ValueError(f"verdicts.power must be in [0.5, 1), got {self.power}")
        if not self.budgets or any(not b > 0 for b in self.budgets) or len(set(self.budgets)) != len(self.budgets):
            raise ValueError(f"verdicts.budgets must be distinct positive numbers, got {list(self.budgets)}")
        for h in self.headline:
            parse_comparison(h)

    def margin(self, gain: float | None) -> float | None:
        """The equivalence margin: ``equivalence_margin`` when set, else ``equivalence_share`` x ``gain`` (the
        SFT-to-best gain on the selection prompts); None where there is neither (no equivalence verdicts)."""
        if self.equivalence_margin > 0:
            return self.equivalence_margin
        if gain is None or not np.isfinite(gain) or gain <= 0 or self.equivalence_share <= 0:
            return None
        return float(self.equivalence_share * gain)


def parse_comparison(text: str) -> tuple[str, str, float | None]:
    """``"ppo-sft"`` -> ("ppo", "sft", None) (any KL); ``"ppo-dpo@1"`` -> ("ppo", "dpo", 1.0). Errors name the
    field ``verdicts.headline``."""
    pair, _, budget = str(text).partition("@")
    a, sep, b = pair.partition("-")
    if not sep or not a.strip() or not b.strip() or a.strip() == b.strip():
        raise ValueError(f"verdicts.headline: {text!r} is not 'a-b' or 'a-b@budget' with two method names")
    kl: float | None = None
    if budget:
        try:
            kl = float(budget)
        except ValueError:
            raise ValueError(f"verdicts.headline: {text!r}: the budget after @ must be a number") from None
        if not kl > 0:
            raise ValueError(f"verdicts.headline: {text!r}: the budget must be > 0")
    return a.strip(), b.strip(), kl


class Resampler:
    """Poisson(1) bootstrap weights, one per prompt identity and draw: ``w[b, i]`` ~ Poisson(1) independently
    (the Poisson bootstrap; a resampled mean is sum_p w_p x_p / sum_p w_p). Every prompt of an identity gets its
    identity's weight (a cluster bootstrap), and every comparison of a seed reads the same weights, so the draws
    of a family are joint."""

    def __init__(self, prompts: Sequence[str], n_boot: int, seed: int) -> None:
        ids = sorted({prompt_identity(p) for p in prompts})
        self.column = {k: j for j, k in enumerate(ids)}
        self.w = np.random.default_rng(seed).poisson(1.0, size=(n_boot, len(ids))).astype(float)
        self.n_boot = n_boot

    def weights(self, prompts: Sequence[str]) -> np.ndarray:
        """(n_boot, len(prompts)) weights of ``prompts`` (their identities' columns)."""
        return self.w[:, [self.column[prompt_identity(p)] for p in prompts]]


def weighted_means(values: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Per draw and checkpoint sum_p w[b, p] values[c, p] / sum_p w[b, p]; NaN where a draw's weights sum to 0.
    values (C, P), w (B, P) -> (B, C)."""
    tot = w.sum(1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(tot > 0, (w @ values.T) / np.where(tot > 0, tot, 1.0), np.nan)


@dataclass(frozen=True, eq=False)
class SeedComparison:
    """One comparison on one seed: the point estimate (``a``, ``b``: ``choose_and_report`` of each) and the
    bootstrap draws of the difference (NaN where a method had no checkpoint within the budget)."""

    diff: float
    a: dict[str, Any]
    b: dict[str, Any]
    draws: np.ndarray


def split_and_choose(ca: Checkpoints, cb: Checkpoints, kl_budget: float | None, test_fraction: float = 0.5
                     ) -> tuple[list[str], list[str], dict[str, Any], dict[str, Any]] | None:
    """The prompts a and b were both evaluated on, split into selection and test, and each method's checkpoint
    chosen on the selection prompts (``choose_and_report``); None when a side is empty or a method has no
    checkpoint within the budget."""
    in_b = set(cb.prompts)
    sel, test = split_prompts([p for p in ca.prompts if p in in_b], test_fraction)
    if not sel or not test:
        return None
    ra, rb = choose_and_report(ca, kl_budget, sel, test), choose_and_report(cb, kl_budget, sel, test)
    return None if ra is None or rb is None else (sel, test, ra, rb)


def comparison_draws(ca: Checkpoints, cb: Checkpoints, kl_budget: float | None, resampler: Resampler,
                     test_fraction: float = 0.5) -> SeedComparison | None:
    """Method a minus method b on one seed, on the prompts both were evaluated on: d = gold_test(a, i_a) -
    gold_test(b, i_b) with i_m the checkpoint ``select_checkpoints`` chooses on the selection prompts; each draw
    reweights selection and test prompts by ``resampler`` and redoes both choices. None when there are no common
    selection or test prompts, or a or b has no checkpoint within the budget on the full sets."""
    chosen = split_and_choose(ca, cb, kl_budget, test_fraction)
    if chosen is None:
        return None
    sel, test, ra, rb = chosen
    w_sel, w_test = resampler.weights(sel), resampler.weights(test)
    (ga_s, ka_s), (gb_s, kb_s) = ca.columns(sel), cb.columns(sel)
    ga_t, gb_t = ca.columns(test)[0], cb.columns(test)[0]
    ia = select_checkpoints(weighted_means(ga_s, w_sel), weighted_means(ka_s, w_sel), kl_budget)
    ib = select_checkpoints(weighted_means(gb_s, w_sel), weighted_means(kb_s, w_sel), kl_budget)
    ta, tb = weighted_means(ga_t, w_test), weighted_means(gb_t, w_test)
    rows = np.arange(len(ia))
    d = ta[rows, np.maximum(ia, 0)] - tb[rows, np.maximum(ib, 0)]
    return SeedComparison(ra["gold"] - rb["gold"], ra, rb, np.where((ia >= 0) & (ib >= 0), d, np.nan))


def final_comparison(ca: Checkpoints, cb: Checkpoints, resampler: Resampler) -> SeedComparison | None:
    """Method a minus method b on one seed when each is read at one checkpoint: with nothing to choose there is no
    selection side, so d = gold(a) - gold(b) on every prompt both were evaluated on, each draw reweighting those
    prompts by ``resampler``. None when they share no prompt."""
    if len(ca.settings) != 1 or len(cb.settings) != 1:
        raise ValueError("final_comparison needs exactly one checkpoint per method")
    in_b = set(cb.prompts)
    common = [p for p in ca.prompts if p in in_b]
    if not common:
        return None
    ra, rb = choose_and_report(ca, None, common, common), choose_and_report(cb, None, common, common)
    assert ra is not None and rb is not None  # no budget: the one checkpoint is always chosen
    w = resampler.weights(common)
    d = weighted_means(ca.columns(common)[0], w)[:, 0] - weighted_means(cb.columns(common)[0], w)[:, 0]
    return SeedComparison(ra["gold"] - rb["gold"], ra, rb, d)


@dataclass(frozen=True, eq=False)
class Estimate:
    """A comparison over seeds: the point estimate, its standard error and how its interval is made.
    ``inference``: "prompts" (one seed), "conditional" (seeds fixed, prompts resampled within each) or "seeds-t"
    (t over per-seed differences, ``df`` = k - 1). ``draws`` (bootstrap inference only): the joint draws."""

    diff: float
    se: float
    inference: str
    per_seed: tuple[float, ...]
    draws: np.ndarray | None = None
    df: int | None = None


def combine_seeds(per_seed: Sequence[SeedComparison], seed_inference: str = "t") -> Estimate:
    """One seed or ``conditional``: d = mean_s d_s, draws D_b = mean_s D_bs (each seed's own prompt draws), se =
    sd_b(D_b). ``t`` with k >= 2 seeds: d = mean_s d_s, se = sd(d_s) / sqrt(k), df = k - 1."""
    if not per_seed:
        raise ValueError("combine_seeds needs at least one seed")
    if seed_inference not in SEED_INFERENCE:
        raise ValueError(f"seed_inference must be one of {SEED_INFERENCE}, got {seed_inference!r}")
    ds = np.array([s.diff for s in per_seed], dtype=float)
    k = len(ds)
    if k >= 2 and seed_inference == "t":
        return Estimate(float(ds.mean()), stderr(ds), "seeds-t", tuple(map(float, ds)),
                        None, k - 1)
    draws = np.mean([s.draws for s in per_seed], axis=0)
    valid = draws[np.isfinite(draws)]
    se = float(valid.std(ddof=1)) if len(valid) > 1 else float("nan")
    return Estimate(float(ds.mean()), se, "prompts" if k == 1 else "conditional", tuple(map(float, ds)), draws)


def family_intervals(estimates: Sequence[Estimate], level: float = 0.95, power: float = 0.8
                     ) -> list[dict[str, float]]:
    """Raw and family-adjusted intervals of the m = len(estimates) comparisons of one family, at family-wise
    level 1 - alpha. Bootstrap estimates (``draws``): z_bj = |D_bj - d_j| / se_j; raw crit c_j = the 1 - alpha
    quantile of z_.j, adjusted crit c = the 1 - alpha quantile of max_j z_bj (simultaneous: all m intervals
    cover at once with probability 1 - alpha). t estimates: c_j = t_{df, 1 - alpha/2}, c = t_{df, 1 - alpha/(2m)}
    (Bonferroni). Interval d_j +- c se_j; minimum detectable difference mde_j = (c + z_power) se_j, z_power the
    ``power`` quantile (of t_{df} for t estimates). Returns per estimate ci_low, ci_high, ci_low_raw,
    ci_high_raw, crit, crit_raw, mde."""
    m = len(estimates)
    if m == 0:
        return []
    alpha = 1.0 - level
    boot = [e for e in estimates if e.draws is not None]
    c_max = float("nan")
    if boot:
        z = np.stack([np.abs(e.draws - e.diff) / e.se if e.se > 0 else np.where(np.isfinite(e.draws), 0.0, np.nan)
                      for e in boot], 1)
        keep = np.isfinite(z).any(1)
        zmax = np.nanmax(np.where(np.isfinite(z[keep]), z[keep], -np.inf), 1)
        c_max = float(np.quantile(zmax, level)) if len(zmax) else float("nan")
    out = []
    j = 0
    for e in estimates:
        if e.draws is not None:
            zj = z[:, j]
            zj = zj[np.isfinite(zj)]
            c_raw = float(np.quantile(zj, level)) if len(zj) else float("nan")
            c, z_pow = c_max, quantile_t(power, None)
            j += 1
        else:
            c_raw, c, z_pow = (quantile_t(1 - alpha / 2, e.df), quantile_t(1 - alpha / (2 * m), e.df),
                               quantile_t(power, e.df))
        se = e.se if np.isfinite(e.se) else float("nan")
        out.append({"ci_low": e.diff - c * se, "ci_high": e.diff + c * se, "ci_low_raw": e.diff - c_raw * se,
                    "ci_high_raw": e.diff + c_raw * se, "crit": c, "crit_raw": c_raw, "mde": (c + z_pow) * se})
    return out


def outcome(ci_low: float, ci_high: float, margin: float | None) -> str:
    """``a_ahead`` when ci_low > 0, ``b_ahead`` when ci_high < 0 (beyond ``RESOLVE_ATOL``), ``equivalent`` when
    -margin <= ci_low and ci_high <= margin, else ``not_resolved`` (also for a NaN interval)."""
    if not (np.isfinite(ci_low) and np.isfinite(ci_high)):
        return "not_resolved"
    if ci_low > RESOLVE_ATOL:
        return "a_ahead"
    if ci_high < -RESOLVE_ATOL:
        return "b_ahead"
    if margin is not None and -margin <= ci_low and ci_high <= margin:
        return "equivalent"
    return "not_resolved"


def verdict_text(v: dict[str, Any]) -> str:
    """One sentence: who is ahead, equivalent within the margin, or not resolved, with the interval (adjusted when
    the verdict carries one, with its family size)."""
    budget = "at any KL" if v["kl_budget"] is None else f"within KL <= {v['kl_budget']:g} nats"
    ci = f"{v['diff']:+.3f} [{v['ci_low']:+.3f}, {v['ci_high']:+.3f}]"
    oc = v.get("outcome") or ("not_resolved" if not v["resolved"] else "a_ahead" if v["ci_low"] > 0 else "b_ahead")
    adj = (f"{v['level']:.0%} family-wise over {v['family_size']} verdicts" if "family_size" in v
           else f"{v.get('level', 0.95):.0%} interval")
    if oc == "not_resolved":
        return f"{v['a']} - {v['b']} {budget}: {ci}, not resolved at this sample size."
    if oc == "equivalent":
        return f"{v['a']} - {v['b']} {budget}: {ci}: equivalent within ±{v['margin']:.3f} ({adj} inside the margin)."
    winner, loser = (v["a"], v["b"]) if oc == "a_ahead" else (v["b"], v["a"])
    side = "above" if oc == "a_ahead" else "below"
    return f"{v['a']} - {v['b']} {budget}: {ci}: **{winner}** ahead of {loser} ({adj} {side} 0)."

