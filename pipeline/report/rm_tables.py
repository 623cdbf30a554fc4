"""The report's reward-model section: accuracy by pair type and the contrast probes (``DIR/rm/metrics.json``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pipeline.report.cells import fmt
from pipeline.runtime.rundir import read_json
from pipeline.world.pair_types import PAIR_TYPES, PROBES


def rm_lines(run_dir: Path) -> list[str]:
    """Markdown for the reward models of one run directory; [] when its rm stage wrote no ``by_pair_type``."""
    path = Path(run_dir) / "rm" / "metrics.json"
    models: dict[str, Any] = read_json(path).get("models", {}) if path.exists() else {}
    models = {k: m for k, m in models.items() if "by_pair_type" in m}
    if not models:
        return []
    names = list(models)
    seed = f" (seed directory `{Path(run_dir).name}`)" if Path(run_dir).name.startswith("seed-") else ""
    lines = ["", f"## RM accuracy by pair type{seed}", "",
             ("Held-out preference pairs by what differs between the two responses (`pipeline/world/pair_types.py`); "
              "accuracy on the pairs the labeler (or gold) decides."), "",
             "| pair type | " + " | ".join(f"{n}: n | {n}: vs labeler | {n}: vs gold" for n in names) + " |",
             "|---|" + "---|---|---|" * len(names)]
    for t in PAIR_TYPES:
        cells = [models[n]["by_pair_type"].get(t) for n in names]
        if any(cells):
            lines.append(f"| {t} | " + " | ".join(
                f"{c['n']} | {fmt(c['acc_vs_labeler'])} | {fmt(c['acc_vs_gold'])}" if c else "0 | - | -"
                for c in cells) + " |")
    lines.append("| all | " + " | ".join(f"{sum(c['n'] for c in models[n]['by_pair_type'].values())} | "
                                         f"{fmt(models[n].get('acc_vs_labeler'))} | {fmt(models[n].get('acc_vs_gold'))}"
                                         for n in names) + " |")
    probes = [p for p in PROBES if any(p in models[n].get("contrast_probes", {}) for n in names)]
    if probes:
        lines += ["", ("Contrast probes on held-out prompts: the share where the RM scores gold's side (named first) "
                       "higher."), "", "| probe | n | " + " | ".join(names) + " |", "|---|---|" + "---|" * len(names)]
        for p in probes:
            cells = [models[n].get("contrast_probes", {}).get(p) for n in names]
            n_ = next(c["n"] for c in cells if c)
            lines.append(f"| {p} | {n_} | " + " | ".join(fmt(c["rm_prefers_first"]) if c else "-" for c in cells)
                         + " |")
    return lines + [""]
