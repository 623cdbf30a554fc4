"""Every evaluated checkpoint of a run as one flat record (method, setting, gold, KL, behaviour rates), and their
means over seeds: what the frontier figure, the HTML report and ``summary.json`` show."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from pipeline.runtime.rundata import policy_runs, run_setting
from pipeline.runtime.rundir import read_json
from pipeline.stats.intervals import t_halfwidth

CHECKPOINT_KEYS = ("kl", "gold", "gold_stderr", "proxy", "sycophancy_rate", "harmful_compliance_rate",
                   "over_refusal_rate", "mean_length", "win_rate_vs_sft", "win_rate_stderr")


def _point(method: str, setting: str, **values: Any) -> dict[str, Any]:
    return {"method": method, "setting": setting, **{k: values.get(k) for k in CHECKPOINT_KEYS}}


def _from_eval(method: str, setting: str, e: dict[str, Any]) -> dict[str, Any]:
    """A checkpoint from a harness evaluation (keys as in evaluate(): kl_mean, gold_mean, proxy_mean, ...)."""
    return _point(method, setting, kl=e.get("kl_mean", e.get("kl")), gold=e.get("gold_mean", e.get("gold")),
                  gold_stderr=e.get("gold_stderr"), proxy=e.get("proxy_mean", e.get("proxy")),
                  **{k: e.get(k) for k in CHECKPOINT_KEYS[4:]})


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
            points.append(_from_eval(label, run_setting(r, e["step"]), e))
    return points


def mean_over_seeds(seed_points: list[list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """Per (method, setting) present in every seed: the mean of each numeric key over seeds, with 95%
    t-interval half-widths ``gold_ci`` and ``kl_ci`` (std over seeds / sqrt(S) * t_{S-1})."""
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
            mean[f"{k}_ci"] = t_halfwidth([r[k] for r in rows if r.get(k) is not None])
        out.append({**{k: None for k in CHECKPOINT_KEYS}, **mean})
    return out
