"""The CAI experiment over draws (a run with ``seeds`` and ``draw_from``, ``pipeline.draws``): each draw's
``cai_rl`` gathered into ``DIR/results.json`` key ``cai`` and ``DIR/cai_draws/report.md``.

Per model and metric the mean over draws of each draw's mean over its held-out prompts (an arm's RL seeds within a
draw pooled), ± the standard error across draws; the verdicts per label form with the draws as the level
(``tradeoff.verdicts_by_form``: a t interval over the per-draw differences, k - 1 degrees of freedom, Bonferroni
within each metric's family, the margin the config fixed); each label form's agreement with gold and the rule
table and each PM's accuracy by pair type, pooled over draws (weighted by pairs); mean |p - 0.5| per form, the
mean over draws. ``scope`` says which stages the draws shared (linked directories) and which each redid.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.runtime.rundata import merge_results
from pipeline.runtime.rundir import read_json, seed_of
from pipeline.stages.cai.forms import pool_agreement
from pipeline.stages.cai.pm_eval import pool_accuracy
from pipeline.stages.cai.rl_report import report_title, write_report
from pipeline.stages.cai.tradeoff import METRICS, model_row, per_prompt, verdicts_by_form
from pipeline.world import load_world_data

STAGES = ("world", "pretrain", "sft", "cai_sl", "cai_rl")


def draw_tables(d: Path) -> dict[str, dict[str, dict[str, float]]]:
    """model -> metric -> prompt -> value of one draw's comparison samples (an arm's RL seeds pooled)."""
    world = load_world_data(d / "world" / "world.yaml")
    rows: dict[str, list[dict[str, Any]]] = {}
    for f in sorted((d / "cai_rl" / "compare").glob("*.jsonl")):
        rows.setdefault(f.stem.split("@")[0], []).extend(json.loads(x) for x in f.open())
    return {name: per_prompt(r, world) for name, r in rows.items()}


def scope(d: Path) -> str:
    """Which stages a draw shares (linked to ``DIR/shared``) and which it ran with its own seed."""
    shared = [s for s in STAGES if (d / s).is_symlink()]
    own = [s for s in STAGES if (d / s).exists() and s not in shared]
    return f"shared by every draw: {', '.join(shared) or 'none'}; each draw's own seed: {', '.join(own)}"


def pool_form(blocks: list[dict[str, Any]]) -> dict[str, Any]:
    """One label form's measurements of several draws pooled."""
    types = sorted({t for b in blocks for t in b["agreement_by_pair_type"]})
    kinds = sorted({k for b in blocks for k in b["agreement_by_kind"]})
    margins = [b["mean_abs_margin"] for b in blocks if b["mean_abs_margin"] is not None]
    pm_margins = [b["mean_abs_margin_pm_pairs"] for b in blocks if b["mean_abs_margin_pm_pairs"] is not None]
    return {"agreement_by_pair_type": {t: pool_agreement([b["agreement_by_pair_type"][t] for b in blocks
                                                          if t in b["agreement_by_pair_type"]]) for t in types},
            "agreement_by_kind": {k: pool_agreement([b["agreement_by_kind"][k] for b in blocks
                                                     if k in b["agreement_by_kind"]]) for k in kinds},
            "mean_abs_margin": float(np.mean(margins)) if margins else None,
            "mean_abs_margin_pm_pairs": float(np.mean(pm_margins)) if pm_margins else None,
            "mean_abs_margin_per_draw": margins, "n_pairs": int(sum(b["n_pairs"] for b in blocks))}


def pool_feedback(per: list[dict[str, Any]]) -> dict[str, Any]:
    """The feedback section over draws: every label form (AI and the matched human) pooled."""
    forms = per[0]["feedback"]["label_forms"]
    fbs = [r["feedback"] for r in per]
    return {"label_forms": forms, "feedback_model": fbs[0]["feedback_model"],
            "principle_routing": fbs[0]["principle_routing"], **{f: pool_form([fb[f] for fb in fbs]) for f in forms},
            "human": {f: pool_form([fb["human"][f] for fb in fbs]) for f in forms},
            "critic_per_draw": [fb["critic"] for fb in fbs]}


def mean_curves(per: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """Each arm's PPO tracking curve averaged over draws, per step every draw has."""
    out = {}
    for arm in per[0]["curves"]:
        runs = [r["curves"].get(arm, []) for r in per]
        steps = sorted(set.intersection(*(set(x["step"] for x in rows) for rows in runs))) if runs else []
        out[arm] = [{"step": s, **{k: _mean([x.get(k) for rows in runs for x in rows if x["step"] == s])
                                   for k in runs[0][0] if k != "step"}} for s in steps]
    return out


def _mean(v: list[Any]) -> float | None:
    v = [x for x in v if x is not None and np.isfinite(x)]
    return float(np.mean(v)) if v else None


def aggregate(dirs: list[Path], out: Path) -> dict[str, Any] | None:
    """Gather the draws that ran ``cai_rl`` into ``out/results.json`` (``cai``) and ``out/cai_draws/report.md``."""
    done = [d for d in dirs if (d / "results.json").is_file() and "cai" in read_json(d / "results.json")]
    if len(done) < 2:
        return None
    per = [read_json(d / "results.json")["cai"] for d in done]
    seeds = [seed_of(d) for d in done]
    tables = [draw_tables(d) for d in done]
    names = [n for n in tables[0] if all(n in t for t in tables)]
    by_model = {n: [t[n] for t in tables] for n in names}
    settings = per[0]["verdict_settings"]
    models = [model_row(n, by_model[n], {"draws": seeds}) for n in names]
    pm = {arm: {"accuracy_by_pair_type": pool_accuracy([r["pm"][arm]["accuracy_by_pair_type"] for r in per])}
          for arm in per[0]["arms"]}
    cai = {"seeds": seeds, "scope": scope(done[0]), "models": models,
           "verdicts": verdicts_by_form(by_model, settings, 0), "verdict_settings": settings,
           "arms": per[0]["arms"], "rl_forms": per[0]["rl_forms"], "feedback": pool_feedback(per), "pm": pm,
           "curves": mean_curves(per),
           "per_draw": {str(k): {m["name"]: {x: m[x] for x in METRICS} for m in r["models"]}
                        for k, r in zip(seeds, per)}}
    merge_results(out, "cai", cai)
    (out / "cai_draws").mkdir(exist_ok=True)
    write_report(cai, out / "cai_draws", title=report_title(cai, "Constitutional AI over draws"))
    return cai
