"""Re-analyse a finished run's verdicts the old way and the new way, side by side.

Old: one uncorrected 95% percentile interval per verdict (``pipeline.stats.power.paired_bootstrap``: prompts
resampled, seeds resampled with replacement), the winner wherever that interval excludes 0. New: the run's
``verdicts`` config (``pipeline.stats.verdicts.compute_verdicts``: joint draws, seeds as a level, one correction per
family, equivalence). Both use the split by prompt identity, so the table isolates the inference. Usage:
``python scripts/reanalyse_verdicts.py DIR [--out table.json]`` (DIR: a run directory, or a multi-seed one
with ``seed-K/``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from pipeline.runtime.rundir import found_seed_dirs
from pipeline.stats.power import paired_bootstrap
from pipeline.stats.verdicts import compute_verdicts, load_per_prompt, verdict_config_of


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    seeds = found_seed_dirs(args.run_dir) or [args.run_dir]
    cfg = verdict_config_of(args.run_dir)
    new = compute_verdicts(seeds, cfg)
    tables = [load_per_prompt(s)[0] for s in seeds]
    rows = []
    for v in new["verdicts"]:
        old = paired_bootstrap([t[v["a"]] for t in tables], [t[v["b"]] for t in tables], v["kl_budget"],
                               n_boot=cfg.n_boot, seed=cfg.seed, test_fraction=cfg.test_fraction)
        old_oc = "-" if old is None else ("not_resolved" if not old["resolved"] else
                                          "a_ahead" if old["ci_low"] > 0 else "b_ahead")
        rows.append({"a": v["a"], "b": v["b"], "kl_budget": v["kl_budget"], "family": v["family"],
                     "family_size": v["family_size"], "diff": v["diff"],
                     "old_ci": None if old is None else [old["ci_low"], old["ci_high"]], "old_outcome": old_oc,
                     "new_ci": [v["ci_low"], v["ci_high"]], "new_ci_raw": [v["ci_low_raw"], v["ci_high_raw"]],
                     "new_outcome": v["outcome"], "mde": v["mde"]})
    print(f"{len(seeds)} seed(s); margin {new['margin']}; families {new['families']}")
    print("| a | b | KL | family (size) | diff | old 95% CI | old | new adjusted CI | new |")
    print("|---|---|---|---|---|---|---|---|---|")
    fmt = lambda c: "-" if c is None else f"[{c[0]:+.3f}, {c[1]:+.3f}]"  # noqa: E731
    for r in rows:
        kb = "any" if r["kl_budget"] is None else f"{r['kl_budget']:g}"
        print(f"| {r['a']} | {r['b']} | {kb} | {r['family']} ({r['family_size']}) | {r['diff']:+.3f} | "
              f"{fmt(r['old_ci'])} | {r['old_outcome']} | {fmt(r['new_ci'])} | {r['new_outcome']} |")
    old_res = sum(r["old_outcome"] in ("a_ahead", "b_ahead") for r in rows)
    new_res = sum(r["new_outcome"] in ("a_ahead", "b_ahead") for r in rows)
    eq = sum(r["new_outcome"] == "equivalent" for r in rows)
    print(f"resolved: old {old_res} of {len(rows)}, new {new_res} (+ {eq} equivalent)")
    if args.out:
        args.out.write_text(json.dumps({"margin": new["margin"], "families": new["families"], "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
