"""The run's verdicts: the declared families of comparisons among the methods that ran, each comparison's
difference per seed on held-out test prompts, combined over seeds and adjusted within its family
(``pipeline.stats.inference`` holds the maths, this module reads a run directory into it)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.runtime.config_io import from_dict
from pipeline.runtime.rundata import EVAL_PROMPTS_FILE, policy_runs, run_setting
from pipeline.runtime.rundir import read_json
from pipeline.stats.inference import (
    Checkpoints,
    Resampler,
    VerdictConfig,
    choose_and_report,
    combine_seeds,
    comparison_draws,
    family_intervals,
    outcome,
    parse_comparison,
    split_prompts,
)

METHOD_ORDER = ("ppo", "grpo", "rloo", "dpo", "online_dpo", "ipo", "online_ipo", "bon")  # a before b in verdicts
# The questions the verdicts answer, each asked when both methods ran: RLHF vs offline DPO, offline vs online
# (on-policy) DPO, PPO vs TRL's GRPO vs RLOO, DPO vs IPO, and every method vs best-of-n. A method outside
# METHOD_ORDER is compared with every other method.
COMPARISONS = (("ppo", "dpo"), ("dpo", "online_dpo"), ("ppo", "online_dpo"), ("ppo", "grpo"), ("ppo", "rloo"),
               ("grpo", "rloo"), ("dpo", "ipo"), ("ipo", "online_ipo"), ("online_dpo", "online_ipo"),
               *((m, "bon") for m in METHOD_ORDER if m != "bon"))


def _table(method: str, rows: dict[str, dict[str, tuple[float, float]]]) -> Checkpoints | None:
    """Checkpoints from {setting: {prompt: (gold, kl)}} on the prompts every setting has (in first-seen order)."""
    if not rows:
        return None
    settings = list(rows)
    common = [p for p in rows[settings[0]] if all(p in rows[s] for s in settings)]
    if not common:
        return None
    gold = np.array([[rows[s][p][0] for p in common] for s in settings], dtype=float)
    kl = np.array([[rows[s][p][1] for p in common] for s in settings], dtype=float)
    return Checkpoints(method, tuple(settings), tuple(common), gold, kl)


def load_per_prompt(out: Path) -> tuple[dict[str, Checkpoints], list[str]]:
    """Per method the per-prompt gold and KL of every checkpoint that has them: SFT from ``sft/samples.jsonl``
    (KL 0; in a draw sharing its SFT model, the draw's own step-0 evaluation: ``draw_sft_rows``), best-of-n from
    ``bon/per_prompt.json``, policy runs from ``<stage>/<run>/eval_prompts.jsonl``.
    Returns the tables and the methods that have checkpoints but no per-prompt data."""
    tables: dict[str, Checkpoints] = {}
    missing: list[str] = []
    sft = out / "sft" / "samples.jsonl"
    if sft.exists():
        by: dict[str, list[float]] = {}
        for line in sft.open():
            row = json.loads(line)
            by.setdefault(row["prompt"], []).append(row["gold"])
        t = _table("sft", {"sft": {p: (float(np.mean(g)), 0.0) for p, g in by.items()}})
        if t is not None:
            tables["sft"] = t
    bon = out / "bon" / "per_prompt.json"
    if bon.exists():
        data = read_json(bon)
        rows_b: dict[str, dict[str, tuple[float, float]]] = {}
        for name, r in data["rms"].items():
            for i, n in enumerate(r["n"]):
                rows_b[f"{name} n={n}"] = {p: (r["gold"][i][j], r["kl"][i][j]) for j, p in enumerate(data["prompts"])}
        if (t := _table("bon", rows_b)) is not None:
            tables["bon"] = t
    elif (out / "results.json").exists() and read_json(out / "results.json").get("bon"):
        missing.append("bon")
    rows_m: dict[str, dict[str, dict[str, tuple[float, float]]]] = {}
    for stage, label, r in policy_runs(out):
        f = out / stage / r["name"] / EVAL_PROMPTS_FILE
        if not f.exists():
            missing.append(label)
            continue
        for line in f.open():
            row = json.loads(line)
            rows_m.setdefault(label, {}).setdefault(run_setting(r, row["step"]), {})[row["prompt"]] = (
                row["gold"], row["kl"])
    for label, rows in rows_m.items():
        if label not in missing and (t := _table(label, rows)) is not None:
            tables[label] = t
    if (out / "sft").is_symlink() and (own := draw_sft_rows(rows_m)) and (t := _table("sft", {"sft": own})):
        tables["sft"] = t
    return tables, sorted(set(missing))


def draw_sft_rows(rows_m: dict[str, dict[str, dict[str, tuple[float, float]]]]) -> dict[str, tuple[float, float]]:
    """SFT's per-prompt gold in a draw that shares its SFT model (``sft/`` a link, ``pipeline.draws``): the first
    policy run's step-0 evaluation, which is the SFT model sampled with this draw's own evaluation seed. The shared
    ``sft/samples.jsonl`` is one sample for every draw, so its noise would be common to all of them and missing
    from the spread of their differences."""
    for rows in rows_m.values():
        for setting, by_prompt in rows.items():
            if setting.endswith(" step=0"):
                return {p: (g, 0.0) for p, (g, _) in by_prompt.items()}
    return {}


def comparison_pairs(methods: list[str]) -> list[tuple[str, str]]:
    """The (a, b) pairs the verdicts compare among ``methods`` (SFT excluded): ``COMPARISONS`` whose methods
    both ran, then every pair with a method outside ``METHOD_ORDER``."""
    ran = set(methods) - {"sft"}
    pairs = [(a, b) for a, b in COMPARISONS if a in ran and b in ran]
    rank = {m: i for i, m in enumerate(METHOD_ORDER)}
    ordered = sorted(ran, key=lambda m: (rank.get(m, len(rank)), m))
    pairs += [(a, b) for i, a in enumerate(ordered) for b in ordered[i + 1:] if a not in rank or b not in rank]
    return pairs


def verdict_family(policies: list[str], has_sft: bool, cfg: VerdictConfig
                   ) -> tuple[dict[str, list[tuple[str, str, float | None]]], list[str]]:
    """The declared families of comparisons (a, b, KL budget or None for any KL) among the methods that ran:
    ``headline`` (``cfg.headline``, in its order) and ``secondary`` (every pair of ``comparison_pairs`` within
    each of ``cfg.budgets``, then each method against SFT at any KL, less the headline ones); with no headline
    declared one family ``all``. Also the declared headline comparisons whose methods did not run."""
    ran = set(policies) | ({"sft"} if has_sft else set())
    rest = [(a, b, kb) for a, b in comparison_pairs(policies) for kb in cfg.budgets]
    rest += [(a, "sft", None) for a in policies] if has_sft else []
    heads, absent = [], []
    for h in cfg.headline:
        a, b, kb = parse_comparison(h)
        (heads if a in ran and b in ran else absent).append((a, b, kb) if a in ran and b in ran else h)
    if not cfg.headline:
        return {"all": rest}, []
    key = {(a, b, kb) for a, b, kb in heads} | {(b, a, kb) for a, b, kb in heads}
    return {"headline": heads, "secondary": [c for c in rest if c not in key]}, absent


def equivalence_gain(best: dict[str, list[dict[str, Any]]]) -> float | None:
    """The SFT-to-best gain the equivalence margin is a share of: per seed, the highest selection-prompt gold of
    any method's checkpoint chosen there (at any KL) minus SFT's, averaged over seeds. Selection prompts only, so
    the test prompts that decide a verdict do not set its margin (biased upward: the maximum over checkpoints)."""
    if "sft" not in best or len(best) < 2:
        return None
    k = len(best["sft"])
    others = [m for m in best if m != "sft" and len(best[m]) == k]
    if not others:
        return None
    return float(np.mean([max(best[m][s]["selection_gold"] for m in others) - best["sft"][s]["selection_gold"]
                          for s in range(k)]))


def compute_verdicts(outs: list[Path], cfg: VerdictConfig | None = None, **overrides: Any) -> dict[str, Any]:
    """The verdicts of every declared family (``verdict_family``) over the run directories ``outs`` (one per
    seed): per comparison and seed the difference on the prompts both methods were evaluated on (selection and
    test split by prompt identity; ``pipeline.stats.inference.comparison_draws``, draws joint across the seed's
    comparisons), combined over seeds (``combine_seeds``: t over seeds, or conditional), adjusted within its family
    (``family_intervals``) and given an ``outcome`` against the equivalence margin. Also the best checkpoint of
    each method, chosen on the selection prompts and scored on the test prompts, per seed. ``overrides``: fields
    of ``cfg`` to replace (``n_boot=300``)."""
    from dataclasses import replace

    cfg = replace(cfg or VerdictConfig(), **overrides)
    loaded = [load_per_prompt(o) for o in outs]
    methods = sorted(set.intersection(*(set(t) for t, _ in loaded))) if loaded else []
    missing = sorted(set().union(*(set(m) for _, m in loaded))) if loaded else []
    per_seed = [{m: tables[m] for m in methods} for tables, _ in loaded]
    rank = {m: i for i, m in enumerate(METHOD_ORDER)}
    policies = sorted((m for m in methods if m != "sft"), key=lambda m: (rank.get(m, len(rank)), m))
    best: dict[str, list[dict[str, Any]]] = {}
    for t in per_seed:
        for m, ck in t.items():
            sel, test = split_prompts(list(ck.prompts), cfg.test_fraction)
            if sel and test and (r := choose_and_report(ck, None, sel, test)) is not None:
                best.setdefault(m, []).append(r)
    margin = cfg.margin(equivalence_gain(best))
    samplers = [Resampler(sorted({p for ck in t.values() for p in ck.prompts}), cfg.n_boot, cfg.seed * 1000 + s)
                for s, t in enumerate(per_seed)]
    families, absent = verdict_family(policies, "sft" in methods, cfg)
    verdicts: list[dict[str, Any]] = []
    for family, comps in families.items():
        found = []
        for a, b, kb in comps:
            per = [comparison_draws(t[a], t[b], kb, samplers[s], cfg.test_fraction) for s, t in enumerate(per_seed)]
            if per and all(p is not None for p in per):
                found.append((a, b, kb, per, combine_seeds(per, cfg.seed_inference)))  # type: ignore[arg-type]
        for (a, b, kb, per, est), iv in zip(found, family_intervals([f[4] for f in found], cfg.level, cfg.power)):
            oc = outcome(iv["ci_low"], iv["ci_high"], margin)
            valid = est.draws[np.isfinite(est.draws)] if est.draws is not None else None
            verdicts.append({
                "a": a, "b": b, "kl_budget": kb, "diff": est.diff, "ci_low": iv["ci_low"], "ci_high": iv["ci_high"],
                "ci_low_raw": iv["ci_low_raw"], "ci_high_raw": iv["ci_high_raw"], "family": family,
                "family_size": len(found), "level": cfg.level, "mde": iv["mde"], "power": cfg.power, "se": est.se,
                "margin": margin, "outcome": oc, "resolved": oc in ("a_ahead", "b_ahead"),
                "inference": est.inference, "df": est.df, "per_seed_diff": list(est.per_seed),
                "n_seeds": len(per), "n_selection": sum(p.a["n_selection"] for p in per),
                "n_test": sum(p.a["n_test"] for p in per),
                "valid_draws": None if valid is None else len(valid), "n_boot": cfg.n_boot,
                "a_gold": float(np.mean([p.a["gold"] for p in per])),
                "b_gold": float(np.mean([p.b["gold"] for p in per])),
                "a_kl": float(np.mean([p.a["kl"] for p in per])), "b_kl": float(np.mean([p.b["kl"] for p in per])),
                "a_settings": [p.a["setting"] for p in per], "b_settings": [p.b["setting"] for p in per]})
    return {"verdicts": verdicts, "best": best, "methods": methods, "missing_per_prompt": missing,
            "n_seeds": len(outs), "margin": margin, "families": {f: len([v for v in verdicts if v["family"] == f])
                                                                  for f in families},
            "headline_absent": absent, "config": to_dict_verdicts(cfg)}


def to_dict_verdicts(cfg: VerdictConfig) -> dict[str, Any]:
    """The verdict config as plain data (lists for tuples), as ``summary.json`` records it."""
    from dataclasses import asdict

    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(cfg).items()}


def verdict_config_of(out: Path) -> VerdictConfig:
    """The verdict config a run recorded in ``DIR/summary.json`` (``verdict_config``), else the default."""
    f = out / "summary.json"
    data = read_json(f).get("verdict_config") if f.exists() else None
    return from_dict(VerdictConfig, data, where=f"{f}: verdict_config") if data else VerdictConfig()
