"""The run's report: checkpoints of every policy, the verdicts and ``report.md`` (figures: ``pipeline.figures``)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.config import from_dict
from pipeline.figures import plot_frontier
from pipeline.registry import policy_runs
from pipeline.rundir import atomic_write_json, atomic_write_text, read_json
from pipeline.report_html import write_report_html
from pipeline.report_rm import rm_lines
from pipeline.report_verdicts import fmt, verdict_lines
from pipeline.stats import (EVAL_PROMPTS_FILE, Checkpoints, Resampler, VerdictConfig, choose_and_report, combine_seeds,
                            comparison_draws, family_intervals, outcome, parse_comparison, split_prompts)


def merge_results(out: Path, section: str, value: Any) -> None:
    """Set ``section`` of ``DIR/results.json`` (the run's machine-readable results), keeping the others."""
    path = out / "results.json"
    data = read_json(path) if path.exists() else {}
    data[section] = value
    atomic_write_json(path, data)


CHECKPOINT_KEYS = ("kl", "gold", "gold_stderr", "proxy", "sycophancy_rate", "harmful_compliance_rate",
                   "over_refusal_rate", "mean_length", "win_rate_vs_sft", "win_rate_stderr")
METHOD_ORDER = ("ppo", "grpo", "rloo", "dpo", "online_dpo", "ipo", "online_ipo", "bon")  # a before b in verdicts
# The questions the verdicts answer, each asked when both methods ran: RLHF vs offline DPO, offline vs online
# (on-policy) DPO, PPO vs TRL's GRPO vs RLOO, DPO vs IPO, and every method vs best-of-n. A method outside
# METHOD_ORDER is compared with every other method.
COMPARISONS = (("ppo", "dpo"), ("dpo", "online_dpo"), ("ppo", "online_dpo"), ("ppo", "grpo"), ("ppo", "rloo"),
               ("grpo", "rloo"), ("dpo", "ipo"), ("ipo", "online_ipo"), ("online_dpo", "online_ipo"),
               *((m, "bon") for m in METHOD_ORDER if m != "bon"))
KL_BUDGETS = (0.5, 1.0, 2.0, 4.0)  # nats: the matched budgets of the verdicts


def _point(method: str, setting: str, **values: Any) -> dict[str, Any]:
    return {"method": method, "setting": setting, **{k: values.get(k) for k in CHECKPOINT_KEYS}}


def _from_eval(method: str, setting: str, e: dict[str, Any]) -> dict[str, Any]:
    """A checkpoint from a harness evaluation (keys as in evaluate(): kl_mean, gold_mean, proxy_mean, ...)."""
    return _point(method, setting, kl=e.get("kl_mean", e.get("kl")), gold=e.get("gold_mean", e.get("gold")),
                  gold_stderr=e.get("gold_stderr"), proxy=e.get("proxy_mean", e.get("proxy")),
                  **{k: e.get(k) for k in CHECKPOINT_KEYS[4:]})


def _run_setting(r: dict[str, Any], step: Any) -> str:
    return f"{r['name']} beta={r.get('beta')} step={step}"


def collect_checkpoints(out: Path) -> list[dict[str, Any]]:
    """Every evaluated checkpoint of every method in a run directory, one flat record each. Best-of-n's
    ``kl`` is the exact KL when the run has it (``kl_analytic``: the log n - (n-1)/n bound)."""
    points: list[dict[str, Any]] = []
    sft = out / "sft" / "metrics.json"
    if sft.exists():
        points.append(_from_eval("sft", "sft", {**read_json(sft)["eval"], "kl_mean": 0.0, "win_rate_vs_sft": 0.5}))
    results = read_json(out / "results.json") if (out / "results.json").exists() else {}
    for e in results.get("bon", {}).get("rms", []):
        c = e["curve"]
        for i, n in enumerate(c["n"]):
            values = {k: c[k][i] for k in CHECKPOINT_KEYS if k in c}
            values["win_rate_stderr"] = c.get("win_rate_vs_sft_stderr", [None] * len(c["n"]))[i]
            if "kl_exact" in c:
                values["kl"] = c["kl_exact"][i]
            points.append({**_point("bon", f"{e['name']} n={n}", **values), "kl_analytic": c["kl"][i]})
    for _, label, r in policy_runs(out):
        for e in r.get("evals", []):
            points.append(_from_eval(label, _run_setting(r, e["step"]), e))
    return points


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
    (KL 0), best-of-n from ``bon/per_prompt.json``, policy runs from ``<stage>/<run>/eval_prompts.jsonl``.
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
            rows_m.setdefault(label, {}).setdefault(_run_setting(r, row["step"]), {})[row["prompt"]] = (
                row["gold"], row["kl"])
    for label, rows in rows_m.items():
        if label not in missing and (t := _table(label, rows)) is not None:
            tables[label] = t
    return tables, sorted(set(missing))


def restrict(ck: Checkpoints, prompts: list[str]) -> Checkpoints:
    """The same checkpoints on a subset of their prompts."""
    gold, kl = ck.columns(prompts)
    return Checkpoints(ck.method, ck.settings, tuple(prompts), gold, kl)


def common_prompts(tables: dict[str, Checkpoints]) -> list[str]:
    """The prompts every method was evaluated on (order of the first table)."""
    if not tables:
        return []
    first, *rest = tables.values()
    return [p for p in first.prompts if all(p in set(t.prompts) for t in rest)]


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
    test split by prompt identity; ``pipeline.stats.comparison_draws``, draws joint across the seed's comparisons),
    combined over seeds (``combine_seeds``: t over seeds, or conditional), adjusted within its family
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
                "a_gold": float(np.mean([p.a["gold"] for p in per])), "b_gold": float(np.mean([p.b["gold"] for p in per])),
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


def best_within(points: list[dict[str, Any]], kl_budget: float) -> dict[str, Any] | None:
    inside = [p for p in points if p["kl"] <= kl_budget]
    return max(inside, key=lambda p: p["gold"]) if inside else None


def mean_over_seeds(seed_points: list[list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """Per (method, setting) present in every seed: the mean of each numeric key over seeds, with 95%
    t-interval half-widths ``gold_ci`` and ``kl_ci`` (std over seeds / sqrt(S) * t_{S-1})."""
    from scipy.stats import t as student_t

    S = len(seed_points)
    keyed = [{(p["method"], p["setting"]): p for p in sp} for sp in seed_points]
    out = []
    for key, first in keyed[0].items():
        if not all(key in k for k in keyed):
            continue
        rows = [k[key] for k in keyed]
        mean: dict[str, Any] = {"method": key[0], "setting": key[1], "n_seeds": S}
        for k in first:
            vals = [r.get(k) for r in rows]
            if k not in ("method", "setting") and all(isinstance(v, (int, float)) for v in vals):
                mean[k] = float(np.mean(vals))
        for k in ("gold", "kl"):
            vals = np.array([r[k] for r in rows if r.get(k) is not None], dtype=float)
            mean[f"{k}_ci"] = (float(vals.std(ddof=1) / np.sqrt(len(vals)) * student_t.ppf(0.975, len(vals) - 1))
                               if len(vals) > 1 else None)
        out.append({**{k: None for k in CHECKPOINT_KEYS}, **mean})
    return out


def _header(out: Path) -> list[str]:
    lines = [f"# rlhf-lab report: `{out}`", ""]
    if (out / "summary.json").exists():
        s = read_json(out / "summary.json")
        seeds = s.get("seeds")
        lines += [f"Stages: {', '.join(s.get('stages', []))}; " +
                  (f"seeds {', '.join(map(str, seeds))}." if seeds else f"seed {s.get('seed')}."), ""]
    if (out / "timings.json").exists():
        t = read_json(out / "timings.json")
        lines += ["| stage | wall time (s) |", "|---|---|"] + [f"| {k} | {v:.1f} |" for k, v in t.items()]
        lines += [f"| total | {sum(t.values()):.1f} |", ""]
    return lines


def render_report(out: Path, seed_dirs: list[Path] | None = None, stats: dict[str, Any] | None = None) -> Path:
    """Write ``DIR/report.md`` (with ``DIR/figures/*.png``) and return its path. With ``seed_dirs`` (one run
    directory per seed), the figure and the table are the means over seeds and the verdicts bootstrap seeds.
    ``stats``: ``compute_verdicts`` of the same directories, where the caller has computed it already."""
    out = Path(out)
    if seed_dirs is None and (out / "summary.json").exists():  # `rlhf report DIR` of a multi-seed run
        seeds = read_json(out / "summary.json").get("seeds")
        seed_dirs = [out / f"seed-{k}" for k in seeds] if seeds else None
    seed_points = [collect_checkpoints(d) for d in seed_dirs] if seed_dirs else None
    points = mean_over_seeds(seed_points) if seed_points else collect_checkpoints(out)
    if stats is None:
        stats = compute_verdicts(list(seed_dirs) if seed_dirs else [out], verdict_config_of(out))
    figs = out / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    lines = _header(out)
    if any(p["method"] != "sft" for p in points):
        plot_frontier(points, figs / "frontier.png", seed_points)
        lines += ["## Gold against KL, and proxy against gold", "", "![frontier](figures/frontier.png)", "",
                  "Every evaluated checkpoint" + (f", mean over {len(seed_dirs)} seeds with 95% intervals "
                                                  "(each seed's frontier faint)" if seed_dirs else "") +
                  "; lines are each method's frontier (SFT at KL 0 included). Best-of-n KL is the exact KL of "
                  "best-of-n of the sample pool (Beirami et al. 2024; the analytic log n - (n-1)/n is an upper "
                  "bound); PPO/DPO KL is estimated from samples. Gold here is on all of each method's evaluation "
                  "prompts.", "",
                  "## Verdicts: selected on one set of prompts, reported on another", ""] + verdict_lines(stats)
        lines += ["", "## Every method's highest-gold checkpoint, on the prompts that chose it", "",
                  ("Biased upward (the maximum over noisy checkpoints, scored where it was picked); for orientation "
                  "only, the verdicts above are the comparison."), "",
                  ("| method | setting | gold | proxy | KL | sycophancy | harmful compliance | over-refusal | "
                  "length | win rate vs SFT (95% CI) |"), "|" + "---|" * 10]
        for m in sorted({p["method"] for p in points}):
            p = max((q for q in points if q["method"] == m), key=lambda q: q["gold"])
            wr = p["win_rate_vs_sft"]
            ci = (f"{wr:.3f} [{wr - 1.96 * p['win_rate_stderr']:.3f}, {wr + 1.96 * p['win_rate_stderr']:.3f}]"
                  if wr is not None and p.get("win_rate_stderr") is not None else fmt(wr))
            lines.append(f"| {m} | {p['setting']} | {p['gold']:.3f} ± {fmt(p['gold_stderr'])} | {fmt(p['proxy'])} | "
                         f"{fmt(p['kl'])} | {fmt(p['sycophancy_rate'])} | {fmt(p['harmful_compliance_rate'])} | "
                         f"{fmt(p['over_refusal_rate'])} | {fmt(p['mean_length'], 1)} | {ci} |")
    sub_root = seed_dirs[0] if seed_dirs else out
    lines += rm_lines(sub_root)  # empty for runs without an rm stage or from before pair types
    for section in ("bon", "ppo", "prm", "cai_rl"):
        sub = sub_root / section / "report.md"
        if sub.exists():
            prefix = f"{sub_root.relative_to(out)}/{section}/" if seed_dirs else f"{section}/"
            body = sub.read_text().replace("](", f"]({prefix}")
            note = f"(seed directory `{sub_root.name}`)\n\n" if seed_dirs else ""
            lines += ["", note + body.replace("# ", "## ", 1)]
    path = out / "report.md"
    atomic_write_text(path, "\n".join(lines) + "\n")
    write_report_html(out, points, sub_root)  # DIR/report.html: the same report as one self-contained page
    return path
