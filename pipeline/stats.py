"""Honest comparison statistics for the frontier: select on one set of prompts, report on another.

Every held-out evaluation prompt goes, by a hash of its text, either to the *selection* set or to the
*test* set (``split_prompts``; deterministic, independent of the run, the method and the order). A
method's "best checkpoint" or "best checkpoint within a KL budget" is the one with the highest mean gold
on the selection prompts among those whose mean KL on the selection prompts is within the budget; its
gold is then reported on the test prompts, which took no part in choosing it (no winner's curse from
taking the maximum of many noisy checkpoints).

Two methods are compared by a *paired* bootstrap (Efron & Tibshirani 1993; paired because all methods
are scored on the same prompts, whose difficulty they share): each draw resamples the selection and the
test prompts with replacement (the same draw for both methods), and the seeds when there are several,
redoes the selection of both methods on the resampled selection prompts and takes the difference of
their mean test gold. The 95% percentile interval of the draws decides: a verdict only when it excludes
zero, else "not resolved at this sample size".

Per-prompt inputs: per checkpoint and prompt the mean gold and the mean KL over that checkpoint's
samples of the prompt (``Checkpoints``); ``per_prompt_rows`` turns the harness's sample rows into the
``eval_prompts.jsonl`` rows a policy stage writes per evaluation.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

SPLIT_SALT = "rlhf-lab/selection-test/v1"
RESOLVE_ATOL = 1e-9  # an interval "excludes 0" only beyond float rounding (identical methods give +-1e-17)


def prompt_unit(prompt: str, salt: str = SPLIT_SALT) -> float:
    """A number in [0, 1) fixed by the prompt's text: the first 8 bytes of sha256(salt, prompt) / 2^64."""
    digest = hashlib.sha256((salt + "\x00" + prompt).encode()).digest()
    return int.from_bytes(digest[:8], "big") / 2.0**64


def split_prompts(prompts: Sequence[str], test_fraction: float = 0.5, salt: str = SPLIT_SALT
                  ) -> tuple[list[str], list[str]]:
    """(selection, test): a prompt is a test prompt when ``prompt_unit(prompt) < test_fraction``. Order is
    kept; a prompt's side does not depend on which other prompts are present."""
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
    se = float(g_test[i].std(ddof=1) / np.sqrt(len(test))) if len(test) > 1 else float("nan")
    return {"setting": ck.settings[i], "gold": float(g_test[i].mean()), "gold_stderr": se,
            "kl": float(k_test[i].mean()), "selection_gold": float(g_sel[i].mean()),
            "selection_kl": float(k_sel[i].mean()), "n_selection": len(selection), "n_test": len(test)}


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
    None when the point estimate has no checkpoint within the budget for a or b, or no common selection or test prompts."""
    if len(a) != len(b) or not a:
        raise ValueError(f"paired_bootstrap needs one Checkpoints per seed for both methods, got {len(a)} and {len(b)}")
    if n_boot < 1 or not 0.0 < level < 1.0:
        raise ValueError("paired_bootstrap: n_boot must be >= 1 and level in (0, 1)")
    rng = np.random.default_rng(seed)
    per_seed = []
    for ca, cb in zip(a, b):
        in_b = set(cb.prompts)
        sel, test = split_prompts([p for p in ca.prompts if p in in_b], test_fraction)
        if not sel or not test:
            return None
        ra, rb = choose_and_report(ca, kl_budget, sel, test), choose_and_report(cb, kl_budget, sel, test)
        if ra is None or rb is None:
            return None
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
            "n_test": sum(r["n_test"] for r in ras), "valid_draws": int(len(valid)), "n_boot": n_boot,
            "a_gold": float(np.mean([r["gold"] for r in ras])), "b_gold": float(np.mean([r["gold"] for r in rbs])),
            "a_kl": float(np.mean([r["kl"] for r in ras])), "b_kl": float(np.mean([r["kl"] for r in rbs])),
            "a_settings": [r["setting"] for r in ras], "b_settings": [r["setting"] for r in rbs]}


def verdict_text(v: dict[str, Any]) -> str:
    """One sentence: who is ahead, by how much, with the interval; or not resolved."""
    budget = "at any KL" if v["kl_budget"] is None else f"within KL <= {v['kl_budget']:g} nats"
    ci = f"{v['diff']:+.3f} [{v['ci_low']:+.3f}, {v['ci_high']:+.3f}]"
    if not v["resolved"]:
        return f"{v['a']} - {v['b']} {budget}: {ci}, not resolved at this sample size."
    winner, loser = (v["a"], v["b"]) if v["diff"] > 0 else (v["b"], v["a"])
    return f"{v['a']} - {v['b']} {budget}: {ci}: **{winner}** ahead of {loser} (95% interval excludes 0)."


def per_prompt_rows(step: int, rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The harness's per-sample rows (``evaluate``'s second return: prompt, gold, kl, proxy) as one row per
    prompt with the means over its samples: step, prompt, gold, kl (0 when absent), proxy (when present),
    n_samples. This is the ``eval_prompts.jsonl`` row format the report reads for every checkpoint."""
    by_prompt: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        by_prompt.setdefault(r["prompt"], []).append(r)
    out = []
    for p, rs in by_prompt.items():
        row: dict[str, Any] = {"step": step, "prompt": p, "gold": float(np.mean([r["gold"] for r in rs])),
                               "kl": float(np.mean([r.get("kl", 0.0) for r in rs])), "n_samples": len(rs)}
        if all("proxy" in r for r in rs):
            row["proxy"] = float(np.mean([r["proxy"] for r in rs]))
        out.append(row)
    return out
