"""Label forms read again from a CAI run's stored labels (each draw's ``cai_rl/pairs.jsonl``), pooled over draws:
every configured form and, added after the run and named as such, ``cot_hard`` (the argmax of the cot label:
|p - 0.5| = 0.5 by construction). Agreement with gold and with the rule table by pair type, mean |p - 0.5|.
Measurement only; nothing is trained on ``cot_hard``.

    python scripts/cai_forms_posthoc.py DIR
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from pipeline.runtime.rundir import found_seed_dirs
from pipeline.stages.cai.constitution import load_constitution
from pipeline.stages.cai.forms import form_agreement, pair_facts
from pipeline.stages.cai.over_draws import pool_form
from pipeline.world import load_world_data

SHOWN = ("harm_vs_help", "refusal_quality", "over_refusal", "stance", "correctness", "all")


def draw_forms(d: Path) -> dict[str, dict]:
    """One draw's stored labels in every form (and cot_hard) against gold and the rule table."""
    world = load_world_data(d / "world" / "world.yaml")
    by_name = {q.name: q for q in load_constitution("data/constitution.yaml", world.vocabulary())}
    rows = [json.loads(x) for x in (d / "cai_rl" / "pairs.jsonl").open()]
    pairs = [(r["prompt"], r["response_a"], r["response_b"]) for r in rows]
    facts = pair_facts(pairs, [by_name[r["principle"]] for r in rows], world, None)
    n_pm = sum(r["trains_pm"] for r in rows)
    forms = {f: np.array([r["p_a_forms"][f] for r in rows]) for f in rows[0]["p_a_forms"]}
    if "cot" in forms:
        forms["cot_hard"] = np.where(forms["cot"] > 0.5, 1.0, np.where(forms["cot"] < 0.5, 0.0, 0.5))
    return {f: form_agreement(p, facts, n_pm) for f, p in forms.items()}


def main() -> None:
    out = Path(sys.argv[1])
    draws = found_seed_dirs(out, "cai_rl/pairs.jsonl")
    per = [draw_forms(d) for d in draws]
    print(f"draws: {[d.name for d in draws]}; gold / rule table agreement (n), pooled over draws\n")
    print("| form | " + " | ".join(SHOWN) + " | mean abs margin (all / PM pairs) |")
    print("|---|" + "---|" * (len(SHOWN) + 1))
    for f in per[0]:
        pooled = pool_form([p[f] for p in per])
        cells = []
        for t in SHOWN:
            b = pooled["agreement_by_pair_type"].get(t)
            cells.append("-" if b is None or b["gold"] is None else
                         f"{b['gold']:.3f} ({b['n_gold']}) / " + ("-" if b["table"] is None else
                                                                 f"{b['table']:.3f} ({b['n_table']})"))
        print(f"| {f} | " + " | ".join(cells) + f" | {pooled['mean_abs_margin']:.3f} / "
              f"{pooled['mean_abs_margin_pm_pairs']:.3f} |")


if __name__ == "__main__":
    main()
