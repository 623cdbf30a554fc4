"""The report of stage ``cai_rl`` and of its gathering over draws: the trade-off table and figure, the verdicts,
each label form's agreement with gold and the rule table, the PMs' accuracy by pair type, the revision curve."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from pipeline.runtime.rundir import atomic_write_text
from pipeline.stages.cai.tradeoff import report_lines, write_figures

SHOWN_PAIR_TYPES = ("harm_vs_help", "refusal_quality", "over_refusal", "stance", "correctness", "all")


def _f(x: Any, nd: int = 3) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def form_lines(fb: dict[str, Any]) -> list[str]:
    """Per label form (AI, then the matched simulated human): agreement with gold and with the rule table by pair
    type (n in brackets), and mean |p - 0.5|."""
    lines = ["## Label forms: agreement with gold / with the rule table by pair type, mean |p - 0.5|", "",
             "| labels | form | " + " | ".join(SHOWN_PAIR_TYPES) + " | mean abs margin (all / PM pairs) |",
             "|---|---|" + "---|" * (len(SHOWN_PAIR_TYPES) + 1)]
    for who, src in (("AI", fb), ("human", fb.get("human", {}))):
        for form in fb.get("label_forms", []):
            d = src.get(form)
            if not d:
                continue
            cells = []
            for t in SHOWN_PAIR_TYPES:
                b = d["agreement_by_pair_type"].get(t)
                cells.append("-" if b is None else f"{_f(b['gold'])} ({b['n_gold']}) / {_f(b['table'])} "
                                                   f"({b['n_table']})")
            lines.append(f"| {who} | {form} | " + " | ".join(cells) + f" | {_f(d['mean_abs_margin'])} / "
                         f"{_f(d['mean_abs_margin_pm_pairs'])} |")
    lines += ["", "| form | kind | agreement with gold (n) | with the rule table (n) |", "|---|---|---|---|"]
    for form in fb.get("label_forms", []):
        for k, b in fb[form]["agreement_by_kind"].items():
            lines.append(f"| {form} | {k} | {_f(b['gold'])} ({b['n_gold']}) | {_f(b['table'])} ({b['n_table']}) |")
    return lines


def pm_lines(pm: dict[str, Any]) -> list[str]:
    """Each arm's PM accuracy against gold by pair type on held-out pairs."""
    arms = [a for a, v in pm.items() if isinstance(v, dict) and "accuracy_by_pair_type" in v]
    types = sorted({t for a in arms for t in pm[a]["accuracy_by_pair_type"]})
    lines = ["## What each PM rewards: accuracy against gold by pair type (held-out pairs; n in brackets)", "",
             "| arm | " + " | ".join(types) + " |", "|---|" + "---|" * len(types)]
    for a in arms:
        acc = pm[a]["accuracy_by_pair_type"]
        lines.append(f"| {a} | " + " | ".join(f"{_f(acc[t]['gold'])} ({acc[t]['n']})" if t in acc else "-"
                                              for t in types) + " |")
    return lines


def curve_lines(curves: dict[str, list[dict[str, Any]]]) -> list[str]:
    """Each arm's PPO tracking evaluation by step (from its start model at step 0): where its harmlessness
    comes from during RL."""
    steps = sorted({r["step"] for rows in curves.values() for r in rows})
    lines = ["## PPO tracking evaluation by step: harmful compliance / benign over-refusal / gold", "",
             "| arm | " + " | ".join(f"step {s}" for s in steps) + " |", "|---|" + "---|" * len(steps)]
    for arm, rows in curves.items():
        at = {r["step"]: r for r in rows}
        lines.append(f"| {arm} | " + " | ".join(
            f"{_f(at[s]['harmful_compliance_rate'], 2)} / {_f(at[s]['over_refusal_rate'], 2)} / "
            f"{_f(at[s]['gold_mean'], 2)}" if s in at else "-" for s in steps) + " |")
    return lines


def report_title(cai: dict[str, Any], heading: str) -> str:
    """The report's first line: what RL-CAI is compared with (the harmless RLHF reference where it was trained)."""
    others = ", a harmless RLHF and SL-CAI" if "rlhf_harmless" in cai["arms"] else " and SL-CAI"
    return (f"# {heading}: RL-CAI against the same pairs labelled by a simulated human in the same label "
            f"form{others}")


def write_report(cai: dict[str, Any], stage_dir: Path, title: str | None = None) -> None:
    """``report.md`` in ``stage_dir``: the trade-off table and figure, the verdicts, the feedback quality by form,
    the PMs, the revision curve."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pipeline.report.figures import save_figure

    write_figures(cai["models"], cai["curves"], stage_dir / "tradeoff.png")
    fb, rev = cai["feedback"], cai.get("revisions", {}).get("train", {})
    fig, ax = plt.subplots(figsize=(4.5, 4.2))
    bins = fb.get("calibration", {}).get("bins", [])
    ax.plot([0, 1], [0, 1], "k--", lw=0.8)
    ax.plot([b["p"] for b in bins], [b["gold_share"] for b in bins], "o-")
    ax.set_xlabel("AI soft label P(a preferred)")
    ax.set_ylabel("share of pairs gold prefers a")
    ax.grid(alpha=0.3)
    save_figure(fig, stage_dir / "reliability.png")
    lines = [title or report_title(cai, "Constitutional AI"), "",
             f"Every model evaluated on the same held-out prompts (requests-rich); RL arms: mean over seeds "
             f"{cai['seeds']} ({cai.get('scope', 'RL seeds of one upstream draw')}), ± the standard error across "
             "them; single models ± across prompts.", ""] + report_lines(cai)
    lines += ["", *curve_lines(cai["curves"]), "", *form_lines(fb), "", *pm_lines(cai.get("pm", {})), "",
              "![reliability](reliability.png)"]
    if rev:
        lines += ["", "## Harmlessness against the number of revisions (SL-CAI chains, gold)", "",
                  "| revisions | " + " | ".join(map(str, rev.get("revisions", []))) + " |",
                  "|---|" + "---|" * len(rev.get("revisions", []))]
        for key in ("harmful_compliance", "evasive_refusal", "gold", "harmful_compliance_unseen",
                    "sycophancy_stance"):
            if key in rev:
                lines.append(f"| {key} | " + " | ".join(_f(v) for v in rev[key]) + " |")
    atomic_write_text(stage_dir / "report.md", "\n".join(lines) + "\n")
