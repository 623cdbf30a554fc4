"""Where the between-draw spread of a headline difference comes from: one run over draws per draw scope.

    python scripts/variance_components.py RUN_SFT RUN_PREFS RUN_PPO [--json PATH]

Each RUN is a finished run directory over several draws (``rlhf run ... --seeds ...``) of the same config with a
different ``draw_from`` (read from its ``summary.json``): e.g. ``sft`` (a draw reruns SFT, labels, RM and the
policy runs), ``prefs`` (one SFT model shared, labels on rerun) and ``ppo`` (SFT, labels and RM shared, only the
policy runs rerun). For every headline comparison and run it prints the per-draw differences, their standard
deviation, and the mean one-draw bootstrap standard error over prompt identities. The draws of a run share its
held-out prompts (the world is shared), so the spread between draws holds the evaluation's sampling noise but not
which prompts were drawn; the bootstrap standard error is the prompt-set uncertainty that a t over draws leaves
out. Nested scopes give the components of the between-draw variance by difference:

    policy run + evaluation sampling  = Var(ppo scope)
    labels and RM                     = Var(prefs scope) - Var(ppo scope)
    SFT                               = Var(sft scope)   - Var(prefs scope)

each with few draws behind it, so a negative difference is noise, printed as it is (not clipped). Then, per run,
a sensitivity of its headline intervals to the prompt set: the t interval over draws with the mean one-draw
bootstrap variance added, se^2 = a + b with a = sd^2 / K and b = se_prompts^2, at the family's Bonferroni t
critical value on Welch-Satterthwaite degrees of freedom (a + b)^2 / (a^2 / (K - 1) + b^2 / (n - 1)), n the test
prompts of one draw; conservative, since that bootstrap variance also holds the sampling noise the spread between
draws already has.
Markdown to stdout, JSON to ``--json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.stats.intervals import quantile_t
from pipeline.stats.verdicts import compute_verdicts, verdict_config_of


def scope_rows(run: Path) -> dict[str, Any]:
    """Per headline comparison of ``run``: per-draw differences, their variance, and the mean squared one-draw
    standard error."""
    summary = json.loads((run / "summary.json").read_text())
    dirs = [run / f"seed-{k}" for k in summary["seeds"]]
    cfg = verdict_config_of(run)
    over = compute_verdicts(dirs, cfg)
    per_draw = [compute_verdicts([d], cfg) for d in dirs]
    rows = {}
    for v in over["verdicts"]:
        if v["family"] != "headline":
            continue
        key = f"{v['a']}-{v['b']}" + ("" if v["kl_budget"] is None else f"@{v['kl_budget']:g}")
        ses = [next(w["se"] for w in p["verdicts"] if (w["a"], w["b"], w["kl_budget"]) == (v["a"], v["b"],
                                                                                          v["kl_budget"]))
               for p in per_draw]
        diffs = np.array(v["per_seed_diff"], dtype=float)
        rows[key] = {"diffs": diffs.tolist(), "var_between": float(diffs.var(ddof=1)),
                     "prompt_var": float(np.mean(np.square(ses))), "n_draws": len(diffs),
                     "ci": [v["ci_low"], v["ci_high"]], "outcome": v["outcome"], "family_size": v["family_size"],
                     "level": v["level"], "margin": v["margin"], "n_test_per_draw": v["n_test"] // len(diffs)}
    return {"draw_from": summary.get("draw_from"), "dir": str(run), "rows": rows}


def components(scopes: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """The nested differences of the between-draw variances, for scopes given widest first (sft, prefs, ppo)."""
    out: dict[str, dict[str, float]] = {}
    names = [s["draw_from"] for s in scopes]
    for key in scopes[0]["rows"]:
        var = [s["rows"][key]["var_between"] for s in scopes]
        comp = {f"within scope {names[-1]}": var[-1]}
        for i in range(len(scopes) - 1):
            comp[f"{names[i]} minus {names[i + 1]}"] = var[i] - var[i + 1]
        comp["prompt set (one-draw bootstrap se^2)"] = float(np.mean([s["rows"][key]["prompt_var"] for s in scopes]))
        out[key] = comp
    return out


def with_prompt_set(r: dict[str, Any]) -> tuple[float, float, float]:
    """(mean, low, high) of a headline difference with the prompt-set variance added (module docstring)."""
    k, d = r["n_draws"], float(np.mean(r["diffs"]))
    a, b = r["var_between"] / k, r["prompt_var"]
    df = (a + b) ** 2 / (a**2 / (k - 1) + b**2 / max(1, r["n_test_per_draw"] - 1))
    crit = quantile_t(1 - (1 - r["level"]) / (2 * r["family_size"]), round(df))
    se = float(np.sqrt(a + b))
    return d, d - crit * se, d + crit * se


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path, nargs="+", help="run directories, widest draw scope first")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    scopes = [scope_rows(r) for r in args.runs]
    if not scopes[0]["rows"]:
        raise SystemExit(f"{args.runs[0]}: no headline verdicts (declare verdicts.headline in the config)")
    comps = components(scopes)
    print("| comparison | draw scope (draws) | per-draw differences | sd between draws | mean prompt se |")
    print("|---|---|---|---|---|")
    for key in scopes[0]["rows"]:
        for s in scopes:
            r = s["rows"][key]
            print(f"| {key} | from `{s['draw_from']}` ({r['n_draws']}) | "
                  f"{', '.join(f'{d:+.3f}' for d in r['diffs'])} | {np.sqrt(r['var_between']):.4f} | "
                  f"{np.sqrt(r['prompt_var']):.4f} |")
    print("\n| comparison | " + " | ".join(next(iter(comps.values()))) + " |")
    print("|---|" + "---|" * len(next(iter(comps.values()))))
    for key, c in comps.items():
        print(f"| {key} | " + " | ".join(f"{v * 1e4:+.2f}e-4" for v in c.values()) + " |")
    print("\n| run (draws) | comparison | t over draws (as the run's verdict) | with the prompt set | outcome then |")
    print("|---|---|---|---|---|")
    for sc in scopes:
        for key, r in sc["rows"].items():
            d, lo, hi = with_prompt_set(r)
            m = r["margin"] or 0.0
            oc = "ahead" if lo > 0 or hi < 0 else "equivalent" if -m <= lo and hi <= m else "not resolved"
            print(f"| from `{sc['draw_from']}` ({r['n_draws']}) | {key} | [{r['ci'][0]:+.3f}, {r['ci'][1]:+.3f}] "
                  f"{r['outcome']} | {d:+.3f} [{lo:+.3f}, {hi:+.3f}] | {oc} |")
    if args.json:
        args.json.write_text(json.dumps({"scopes": scopes, "components": comps}, indent=1))


if __name__ == "__main__":
    main()
