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
from pipeline.stages.prm.error_kinds import GENERATOR_KINDS, INJECTIONS, auc_by_kind
from pipeline.stages.prm.labels import aggregate, majority_estimate, step_metrics, weighted_vote_estimate
from pipeline.stages.prm.prm_config import Config, Solution
from pipeline.stats.inference import Estimate, Resampler, SeedComparison, combine_seeds, family_intervals, outcome
from pipeline.stats.intervals import stderr, t_interval

VERDICT_PAIRS = (("prm_min", "orm_min"), ("prm_min", "orm"), ("prm_min", "majority"), ("prm_min", "likelihood"))
NOLIK_PAIRS = (("prm_min_nolik", "orm_min_nolik"), ("prm_min_nolik", "majority"))  # on the sub-pool, no feature
# verifier-weighted vote (``labels.weighted_vote_estimate``), each list its own family: with the feature at the
# verdict N; without it on the sub-pool, against one random sample (N = 1: does the verifier still select below it?)
VOTE_PAIRS = (("prm_vote", "prm_min"), ("prm_vote", "majority"), ("prm_vote", "orm_min_vote"))
NOLIK_VOTE_PAIRS = (("prm_vote_nolik", "random_sub"), ("prm_min_nolik", "random_sub"), ("prm_vote_nolik", "majority"),
                    ("prm_vote_nolik", "orm_min_vote_nolik"))
SEED_INFERENCE = ("two_stage", "t")  # Config.seed_inference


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


def complete_only(scores: np.ndarray, sols: Sequence[Solution]) -> np.ndarray:
    """Scores with every solution that writes fewer steps than its question has operators ranked below every
    other (kept in order among themselves, above no answer): the min over a shorter list of noisy reads is larger
    in expectation, so without this a weak verifier prefers solutions that skip steps. The operator count is read
    from the question, not from gold."""
    short = np.array([s.n_written < s.n_steps for s in sols])
    return np.where(short & np.isfinite(scores), scores - 1e6, scores)


def selected_shape(scores: np.ndarray, pool: Sequence[Solution], P: int, N: int, n: int) -> dict[str, float]:
    """What best-of-``n`` by ``scores`` (P, N) selects, in expectation over n-subsets: its steps written, the
    share writing fewer steps than the question's operators, and the share of subsets whose top score is tied
    between different responses (a tie is broken by pool position). Shows why a verifier selects below N = 1."""
    written = np.array([s.n_written for s in pool], dtype=float).reshape(P, N)
    short = np.array([s.n_written < s.n_steps for s in pool], dtype=float).reshape(P, N)
    texts = np.array([s.response for s in pool], dtype=object).reshape(P, N)
    tied = []
    for p in range(P):
        top = scores[p] == np.max(scores[p])
        tied.append(float(len(set(texts[p][top])) > 1))
    return {"written": float(np.mean([bon_estimate(scores[p], written[p], n) for p in range(P)])),
            "needed": float(np.mean([s.n_steps for s in pool])),
            "short": float(np.mean([bon_estimate(scores[p], short[p], n) for p in range(P)])),
            "pool_short": float(short.mean()), "top_tied_in_pool": float(np.mean(tied)), "n": n}


def values(pool: Sequence[Solution], P: int, N: int) -> dict[str, np.ndarray]:
    """(P, N) gold correctness and valid-derivation indicators of the pool (measurement only)."""
    return {"accuracy": np.array([s.correct for s in pool], dtype=float).reshape(P, N),
            "process_correct": np.array([s.process == 1.0 for s in pool], dtype=float).reshape(P, N)}


def bon_table(selectors: dict[str, np.ndarray | None], vals: dict[str, np.ndarray], answers: list[list[int | None]],
              ns: Sequence[int], subsets: int, seed: int, vote: Sequence[str] = ()
              ) -> dict[str, dict[int, dict[str, np.ndarray]]]:
    """selector -> N -> value -> (P,) per-problem estimates. A selector None is majority vote; one named in
    ``vote`` is the verifier-weighted vote with its scores as weights (``labels.weighted_vote_estimate``); a name
    starting "random" is one random sample at every N (the pool mean); "pass_at_n" selects by the value itself
    (the oracle)."""
    rng = np.random.default_rng(seed)
    P = vals["accuracy"].shape[0]
    out: dict[str, dict[int, dict[str, np.ndarray]]] = {}
    for name, sel in selectors.items():
        out[name] = {}
        for n in ns:
            est = {k: np.zeros(P) for k in vals}
            for p in range(P):
                if name.startswith("random"):
                    for k, v in vals.items():
                        est[k][p] = v[p].mean()
                    continue
                if sel is None or name in vote:
                    how = majority_estimate if sel is None else weighted_vote_estimate
                    args = () if sel is None else (sel[p],)
                    est["accuracy"][p], est["process_correct"][p] = how(
                        answers[p], *args, vals["accuracy"][p], vals["process_correct"][p], n, subsets, rng)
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


def two_stage(per_seed: Sequence[np.ndarray], w: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Two-stage bootstrap draws of the mean paired difference: per draw b, k seeds drawn with replacement from the
    k replicates and the problems reweighted by ``w[b]`` (Poisson, shared by the seeds: one problem set), D_b =
    mean over the drawn seeds of sum_p w_bp d_sp / sum_p w_bp. per_seed: k arrays (P,), w (B, P) -> (B,)."""
    d = np.stack(per_seed)  # (k, P)
    tot = np.where(w.sum(1) > 0, w.sum(1), 1.0)
    means = (w @ d.T) / tot[:, None]  # (B, k): each seed's resampled mean
    pick = rng.integers(0, len(per_seed), size=means.shape)
    return np.take_along_axis(means, pick, 1).mean(1)


def verdicts(tables: Sequence[dict[str, dict[int, dict[str, np.ndarray]]]], problems: Sequence[str], n: int,
             margin: float, n_boot: int = 2000, level: float = 0.95, boot_seed: int = 0,
             pairs: Sequence[tuple[str, str]] = VERDICT_PAIRS, seed_inference: str = "two_stage", tag: str = ""
             ) -> list[dict[str, Any]]:
    """a - b at N = ``n`` for each of ``pairs``, one family per value (accuracy, process_correct), in the report's
    verdict format (``pipeline.stats.inference``). Per seed the mean paired difference over problems and its
    Poisson-bootstrap draws by problem identity. Over seeds (conditional on the one generator pool): "two_stage"
    (problems and verifier seeds resampled together, ``two_stage``; simultaneous max-|z| intervals over the
    family) or "t" (t over seeds, k - 1 df, Bonferroni; drops the problems' variance). ``tag`` names the family
    apart from another set of pairs at the same N."""
    if seed_inference not in SEED_INFERENCE:
        raise ValueError(f"seed_inference must be one of {SEED_INFERENCE}, got {seed_inference!r}")
    resampler = Resampler(list(problems), n_boot, boot_seed)
    w = resampler.weights(list(problems))
    pairs = [(a, b) for a, b in pairs if all(a in t and b in t and n in t[a] and n in t[b] for t in tables)]
    out = []
    for metric in ("accuracy", "process_correct"):
        ests, meta = [], []
        for a, b in pairs:
            per_seed, diffs = [], []
            for t in tables:
                d = t[a][n][metric] - t[b][n][metric]
                draws = (w @ d) / np.where(w.sum(1) > 0, w.sum(1), 1.0)
                diffs.append(d)
                per_seed.append(SeedComparison(float(d.mean()), {"gold": float(t[a][n][metric].mean())},
                                               {"gold": float(t[b][n][metric].mean())}, draws))
            if seed_inference == "two_stage" and len(tables) >= 2:
                D = two_stage(diffs, w, np.random.default_rng(boot_seed + 1))  # the same seed draws per pair: joint
                ds = [s.diff for s in per_seed]
                ests.append(Estimate(float(np.mean(ds)), float(np.std(D, ddof=1)), "two-stage", tuple(ds), D))
            else:
                ests.append(combine_seeds(per_seed, "t"))
            meta.append((a, b, per_seed))
        for e, iv, (a, b, per_seed) in zip(ests, family_intervals(ests, level), meta):
            out.append({"a": a, "b": b, "metric": metric, "n": n, "diff": e.diff, "se": e.se,
                        "ci_low": iv["ci_low"], "ci_high": iv["ci_high"], "ci_low_raw": iv["ci_low_raw"],
                        "ci_high_raw": iv["ci_high_raw"], "family": f"bon_{metric}@{n}{tag}", "family_size": len(ests),
                        "mde": iv["mde"], "outcome": outcome(iv["ci_low"], iv["ci_high"], margin), "margin": margin,
                        "level": level, "inference": e.inference, "df": e.df, "n_seeds": len(per_seed),
                        "per_seed_diff": list(e.per_seed), "a_value": float(np.mean([s.a["gold"] for s in per_seed])),
                        "b_value": float(np.mean([s.b["gold"] for s in per_seed])), "n_problems": len(problems),
                        "kl_budget": None, "resolved": outcome(iv["ci_low"], iv["ci_high"], None) != "not_resolved"})
    return out


def step_aucs(reads: dict[str, Sequence[np.ndarray]], sols: Sequence[Solution],
              injected: dict[str, Sequence[np.ndarray]] | None = None, inj_sols: Sequence[Solution] = ()
              ) -> dict[str, dict[str, Any]]:
    """Per verifier, ``step_metrics`` of its segment reads against the world's step truth on held-out solutions
    (segments up to the first wrong one: accuracy, error recall, AUC, share right) and ``by_kind``: AUC by the kind
    of the first wrong segment (``error_kinds.auc_by_kind``) on the generator's solutions and, where ``injected``
    has the verifier, on the solutions with injected errors."""
    truths = [s.truth for s in sols]
    out: dict[str, dict[str, Any]] = {}
    for name, probs in reads.items():
        segs = [p[: len(s.ends)] for p, s in zip(probs, sols)]
        by = auc_by_kind(segs, [s.kinds for s in sols], GENERATOR_KINDS)
        if injected and name in injected:
            inj = auc_by_kind([p[: len(s.ends)] for p, s in zip(injected[name], inj_sols)],
                              [s.kinds for s in inj_sols], [f"injected_{h}" for h in INJECTIONS])
            by |= {k: v for k, v in inj.items() if k.startswith("injected")}
        out[name] = step_metrics(segs, truths) | {"by_kind": by}
    return out


def _nanmean(xs: Sequence[float]) -> float:
    x = np.asarray(xs, dtype=float)
    x = x[np.isfinite(x)]
    return float(x.mean()) if len(x) else float("nan")


def step_auc_over_seeds(per_seed: Sequence[dict[str, dict[str, Any]]]) -> dict[str, Any]:
    """``step_auc``: verifier -> error kind ("all", the generator's kinds, "injected" and each injection) -> the
    mean AUC over the seeds that read it; ``step_auc_by_kind``: the same kind-major; ``step_auc_detail``: per-seed
    AUCs, accuracy, error recall and the counts of segments and of errors by kind."""
    names = list(dict.fromkeys(n for s in per_seed for n in s))
    got = {n: [s[n] for s in per_seed if n in s] for n in names}  # extras: the first seed only, unless asked for
    mean = {n: {"all": _nanmean([m.get("auc", np.nan) for m in got[n]])} |
            {k: _nanmean([m["by_kind"][k]["auc"] for m in got[n] if k in m["by_kind"]])
             for k in got[n][0]["by_kind"] if k != "all"} for n in names}
    kinds = list(dict.fromkeys(k for v in mean.values() for k in v))
    detail = {n: {"auc_per_seed": [m.get("auc", float("nan")) for m in got[n]],
                  "by_kind_per_seed": {k: [m["by_kind"][k]["auc"] for m in got[n]] for k in got[n][0]["by_kind"]},
                  "n_errors": {k: v["n_errors"] for k, v in got[n][0]["by_kind"].items()},
                  "accuracy": float(_nanmean([m.get("accuracy", np.nan) for m in got[n]])),
                  "error_recall": float(_nanmean([m.get("error_recall", np.nan) for m in got[n]])),
                  "n_segments": got[n][0].get("n_segments", 0)} for n in names}
    by_kind = {k: {n: mean[n][k] for n in names if k in mean[n]} for k in kinds}
    return {"step_auc": mean, "step_auc_by_kind": by_kind, "step_auc_detail": detail}


def budget_rows(scores: dict[str, list[np.ndarray]], info: dict[str, dict[str, Any]], pool: Sequence[Solution],
                P: int, cfg: Config, seed: int = 0) -> list[dict[str, Any]]:
    """``label_budget``: per budget model, best-of-``budget_n`` accuracy and process_correct on the first P
    problems of the sub-pool ``pool`` (PRM and PRM-MC by their min; the ORM by its EOS read, and as ``orm_min`` by
    the min of its per-step reads), with the labelled solutions, labels and the replicate ``seed``."""
    N = cfg.sub_size
    vals = values(pool[: P * N], P, N)
    rows = []
    for name, probs in scores.items():
        kind = info[name]["kind"]
        reads = [("orm", "orm"), ("orm_min", "orm_min")] if kind == "orm" else [(kind, "prm_min")]
        for label, how in reads:
            sel = selector_scores(probs, pool[: P * N], how).reshape(P, N)
            row = {"name": label, "n_solutions": info[name]["n_solutions"], "n_labels": info[name]["n_labels"],
                   "budget": info[name]["budget"], "n": cfg.budget_n, "n_problems": P, "seed": seed,
                   "steps": info[name].get("steps")}
            for k, v in vals.items():
                est = np.array([bon_estimate(sel[p], v[p], cfg.budget_n) for p in range(P)])
                row |= {k: float(est.mean()), f"{k}_stderr": stderr(est, below_two=0.0)}
            rows.append(row)
    return sorted(rows, key=lambda r: (r["name"], r["n_solutions"]))


def budget_summary(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """``label_budget_summary``: per (model, labelled solutions) the mean over replicate seeds of the
    ``budget_rows`` values, their per-seed values and a 95% t interval over seeds (one seed: none)."""
    keys = list(dict.fromkeys((r["name"], r["n_solutions"]) for r in rows))
    out = []
    for name, m in keys:
        have = [r for r in rows if r["name"] == name and r["n_solutions"] == m]
        row: dict[str, Any] = {"name": name, "n_solutions": m, "n_labels": have[0]["n_labels"], "n": have[0]["n"],
                               "n_problems": have[0]["n_problems"], "n_seeds": len(have)}
        for k in ("accuracy", "process_correct"):
            per = [r[k] for r in have]
            _, lo, hi = t_interval(per)
            row |= {k: float(np.mean(per)), f"{k}_per_seed": per, f"{k}_ci_low": lo, f"{k}_ci_high": hi}
        out.append(row)
    return out
