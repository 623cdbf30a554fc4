"""Where the between-draw spread of a headline difference comes from: one run over draws per draw scope.

    python scripts/variance_components.py RUN_SFT RUN_PREFS RUN_PPO [--json PATH]

Each RUN is a finished run directory over several draws (``rlhf run ... --seeds ...``) of the same config with a
different ``draw_from`` (read from its ``summary.json``): e.g. ``sft`` (a draw reruns SFT, labels, RM and the
policy runs), ``prefs`` (one SFT model shared, labels on rerun) and ``ppo`` (SFT, labels and RM shared, only the
policy runs rerun). For every headline comparison and run it prints the variance of the per-draw differences
(``pipeline.stats.verdicts``, t over draws) and the mean within-draw variance from the prompts (each draw's own
one-draw bootstrap standard error, squared). Nested scopes give the components by difference:

    prompts            = mean_d se_d^2                        (evaluation noise of one draw)
    policy run         = Var(ppo scope)   - prompts
    labels and RM      = Var(prefs scope) - Var(ppo scope)
    SFT                = Var(sft scope)   - Var(prefs scope)

each with few draws behind it, so a negative difference is noise, printed as it is (not clipped). Markdown to
stdout, JSON to ``--json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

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
                     "prompt_var": float(np.mean(np.square(ses))), "n_draws": len(diffs)}
    return {"draw_from": summary.get("draw_from"), "dir": str(run), "rows": rows}


def components(scopes: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """The nested differences, for scopes given widest first (sft, prefs, ppo)."""
    out: dict[str, dict[str, float]] = {}
    names = [s["draw_from"] for s in scopes]
    for key in scopes[0]["rows"]:
        var = [s["rows"][key]["var_between"] for s in scopes]
        prompts = float(np.mean([s["rows"][key]["prompt_var"] for s in scopes]))
        comp = {"prompts": prompts, f"within scope {names[-1]}": var[-1] - prompts}
        for i in range(len(scopes) - 1):
            comp[f"{names[i]} minus {names[i + 1]}"] = var[i] - var[i + 1]
        out[key] = comp
    return out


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
    if args.json:
        args.json.write_text(json.dumps({"scopes": scopes, "components": comps}, indent=1))


if __name__ == "__main__":
    main()
