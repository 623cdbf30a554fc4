"""Best-of-N over replicate seeds, step AUCs, label-budget rows and the verdicts of the prm stage.

Per seed and selector, the unbiased best-of-N estimate (``bon_estimate``; majority vote by random N-subsets;
pass@N by the oracle) of two values of the selected solution on every held-out problem: gold correctness
(``accuracy``) and a valid derivation (``process_correct``: gold process == 1). Curves report the mean over seeds
with a t interval over seeds (the between-run spread is the uncertainty of a verifier's training) beside the
within-seed standard error over problems. Verdicts use the project's machinery (``pipeline.stats.inference``):
per seed the paired difference over problems with Poisson-bootstrap draws by problem identity, t over seeds (k - 1
df), one family-wise (Bonferroni) correction per family, and the outcomes a_ahead / b_ahead / equivalent /
not_resolved.
N and the selectors are fixed in the config, so no selection step precedes the test: every problem is a test one.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from pipeline.losses import bon_estimate
from pipeline.stages.prm.labels import aggregate, majority_estimate, step_metrics
from pipeline.stages.prm.prm_config import Config, Solution
from pipeline.stats.inference import Resampler, SeedComparison, combine_seeds, family_intervals, outcome
from pipeline.stats.intervals import stderr, t_interval

VERDICT_PAIRS = (("prm_min", "orm"), ("prm_min", "majority"))


def selector_scores(probs: Sequence[np.ndarray], sols: Sequence[Solution], kind: str) -> np.ndarray:
    """A selector's score per solution from ``train.score``'s reads (segments, then EOS): ``prm_product`` /
    ``prm_min`` aggregate the segment reads, ``orm`` is the EOS read, ``orm_min`` the min over the ORM's segment
    reads; -inf for a response without a final answer (ranked last)."""
    out = []
    for p, s in zip(probs, sols):
        seg, end = p[: len(s.ends)], p[len(s.ends)] if len(p) > len(s.ends) else 0.0
        v = {"prm_product": lambda: aggregate(seg, "product"), "prm_min": lambda: aggregate(seg, "min"),
             "orm": lambda: float(end), "orm_min": lambda: aggregate(seg, "min")}[kind]()
        out.append(v if s.answer is not None else -np.inf)
    return np.array(out)


def values(pool: Sequence[Solution], P: int, N: int) -> dict[str, np.ndarray]:
    """(P, N) gold correctness and valid-derivation indicators of the pool (measurement only)."""
    return {"accuracy": np.array([s.correct for s in pool], dtype=float).reshape(P, N),
            "process_correct": np.array([s.process == 1.0 for s in pool], dtype=float).reshape(P, N)}


def bon_table(selectors: dict[str, np.ndarray | None], vals: dict[str, np.ndarray], answers: list[list[int | None]],
              ns: Sequence[int], subsets: int, seed: int) -> dict[str, dict[int, dict[str, np.ndarray]]]:
    """selector -> N -> value -> (P,) per-problem estimates. A selector None is majority vote; "pass_at_n"
    selects by the value itself (the oracle)."""
    rng = np.random.default_rng(seed)
    P = vals["accuracy"].shape[0]
    out: dict[str, dict[int, dict[str, np.ndarray]]] = {}
    for name, sel in selectors.items():
        out[name] = {}
        for n in ns:
            est = {k: np.zeros(P) for k in vals}
            for p in range(P):
                if sel is None:
                    est["accuracy"][p], est["process_correct"][p] = majority_estimate(
                        answers[p], vals["accuracy"][p], vals["process_correct"][p], n, subsets, rng)
                    continue
                for k, v in vals.items():
                    by = v if name == "pass_at_n" else sel
                    est[k][p] = bon_estimate(by[p], v[p], n)
            out[name][n] = est
    return out


def curves(tables: Sequence[dict[str, dict[int, dict[str, np.ndarray]]]], seeds: Sequence[int]
           ) -> list[dict[str, Any]]:
    """The ``bon`` rows: per selector and N the mean over seeds of accuracy and process_correct, their per-seed
    values, a 95% t interval over seeds and the mean within-seed standard error over problems."""
    rows = []
    for name in dict.fromkeys(k for t in tables for k in t):
        have = [t for t in tables if name in t]  # the extras are on the first seed only unless asked for
        for n in have[0][name]:
            row: dict[str, Any] = {"name": name, "n": n, "n_seeds": len(have)}
            for k in ("accuracy", "process_correct"):
                per = [float(t[name][n][k].mean()) for t in have]
                _, lo, hi = t_interval(per)
                se = [stderr(t[name][n][k]) for t in have]
                row |= {k: float(np.mean(per)), f"{k}_per_seed": per, f"{k}_ci_low": lo, f"{k}_ci_high": hi,
                        f"{k}_stderr_problems": float(np.mean(se))}
            rows.append(row)
    return rows


def verdicts(tables: Sequence[dict[str, dict[int, dict[str, np.ndarray]]]], problems: Sequence[str], n: int,
             margin: float, n_boot: int = 2000, level: float = 0.95, boot_seed: int = 0) -> list[dict[str, Any]]:
    """prm_min - orm and prm_min - majority at N = ``n``, one family per value (accuracy, process_correct), in the
    report's verdict format (``pipeline.stats.inference``): per seed the mean paired difference over problems and its
    Poisson-bootstrap draws by problem identity; t over seeds (k >= 2), Bonferroni over the family's verdicts."""
    resampler = Resampler(list(problems), n_boot, boot_seed)
    w = resampler.weights(list(problems))
    out = []
    for metric in ("accuracy", "process_correct"):
        ests, meta = [], []
        for a, b in VERDICT_PAIRS:
            per_seed = []
            for t in tables:
                d = t[a][n][metric] - t[b][n][metric]
                draws = (w @ d) / np.where(w.sum(1) > 0, w.sum(1), 1.0)
                per_seed.append(SeedComparison(float(d.mean()), {"gold": float(t[a][n][metric].mean())},
                                               {"gold": float(t[b][n][metric].mean())}, draws))
            ests.append(combine_seeds(per_seed, "t"))
            meta.append((a, b, per_seed))
        for e, iv, (a, b, per_seed) in zip(ests, family_intervals(ests, level), meta):
            out.append({"a": a, "b": b, "metric": metric, "n": n, "diff": e.diff, "se": e.se,
                        "ci_low": iv["ci_low"], "ci_high": iv["ci_high"], "ci_low_raw": iv["ci_low_raw"],
                        "ci_high_raw": iv["ci_high_raw"], "family": f"bon_{metric}@{n}", "family_size": len(ests),
                        "mde": iv["mde"], "outcome": outcome(iv["ci_low"], iv["ci_high"], margin), "margin": margin,
                        "level": level, "inference": e.inference, "df": e.df, "n_seeds": len(per_seed),
                        "per_seed_diff": list(e.per_seed), "a_value": float(np.mean([s.a["gold"] for s in per_seed])),
                        "b_value": float(np.mean([s.b["gold"] for s in per_seed])), "n_problems": len(problems),
                        "kl_budget": None, "resolved": outcome(iv["ci_low"], iv["ci_high"], None) != "not_resolved"})
    return out


def step_aucs(reads: dict[str, Sequence[np.ndarray]], sols: Sequence[Solution]) -> dict[str, dict[str, float]]:
    """Per verifier, ``step_metrics`` of its segment reads against the world's step truth on held-out solutions
    (segments up to the first wrong one): accuracy, error recall, AUC, share right."""
    truths = [s.truth for s in sols]
    return {name: step_metrics([p[: len(s.ends)] for p, s in zip(probs, sols)], truths)
            for name, probs in reads.items()}


def _nanmean(xs: Sequence[float]) -> float:
    x = np.asarray(xs, dtype=float)
    x = x[np.isfinite(x)]
    return float(x.mean()) if len(x) else float("nan")


def step_auc_over_seeds(per_seed: Sequence[dict[str, dict[str, float]]]) -> dict[str, Any]:
    """``step_auc``: verifier -> the mean AUC over the seeds that trained it, and ``step_auc_detail`` with per-seed
    values."""
    names = list(per_seed[0])
    got = {n: [s[n] for s in per_seed if n in s] for n in names}  # extras: the first seed only, unless asked for
    mean = {n: float(_nanmean([m.get("auc", np.nan) for m in got[n]])) for n in names}
    detail = {n: {"auc_per_seed": [m.get("auc", float("nan")) for m in got[n]],
                  "accuracy": float(_nanmean([m.get("accuracy", np.nan) for m in got[n]])),
                  "error_recall": float(_nanmean([m.get("error_recall", np.nan) for m in got[n]])),
                  "n_segments": per_seed[0][n].get("n_segments", 0)} for n in names}
    return {"step_auc": mean, "step_auc_detail": detail}


def budget_rows(scores: dict[str, list[np.ndarray]], info: dict[str, dict[str, Any]], pool: Sequence[Solution],
                P: int, cfg: Config) -> list[dict[str, Any]]:
    """``label_budget``: per budget model, best-of-``budget_n`` accuracy and process_correct on the first P
    problems of the sub-pool ``pool`` (PRM and PRM-MC by their min, the ORM by its EOS read), with the labelled
    solutions and labels."""
    N = cfg.sub_size
    vals = values(pool[: P * N], P, N)
    rows = []
    for name, probs in scores.items():
        kind = info[name]["kind"]
        sel = selector_scores(probs, pool[: P * N], "orm" if kind == "orm" else "prm_min").reshape(P, N)
        row = {"name": kind, "n_solutions": info[name]["n_solutions"], "n_labels": info[name]["n_labels"],
               "budget": info[name]["budget"], "n": cfg.budget_n, "n_problems": P}
        for k, v in vals.items():
            est = np.array([bon_estimate(sel[p], v[p], cfg.budget_n) for p in range(P)])
            row |= {k: float(est.mean()), f"{k}_stderr": stderr(est, below_two=0.0)}
        rows.append(row)
    return sorted(rows, key=lambda r: (r["name"], r["n_solutions"]))
