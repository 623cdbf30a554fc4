"""The run's ``report.md``: the frontier figure, the verdicts, every method's best checkpoint and the stages'
own report sections (figures: ``pipeline.report.figures``; the same report as one HTML page:
``pipeline.report.html``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pipeline.report.answer import answer_lines
from pipeline.report.cells import fmt
from pipeline.report.checkpoints import collect_checkpoints, mean_over_seeds
from pipeline.report.figures import plot_frontier
from pipeline.report.html import write_report_html
from pipeline.report.rm_tables import rm_lines
from pipeline.report.verdict_text import verdict_lines
from pipeline.runtime.rundir import atomic_write_text, read_json, seed_dir
from pipeline.stats.verdicts import compute_verdicts, verdict_config_of


def _header(out: Path, stats: dict[str, Any]) -> list[str]:
    summary = read_json(out / "summary.json") if (out / "summary.json").exists() else None
    lines = [f"# rlhf-lab report: `{out}`", ""] + answer_lines(stats, summary)  # the answer first, before any table
    if summary is not None:
        s = summary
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
        seed_dirs = [seed_dir(out, k) for k in seeds] if seeds else None
    seed_points = [collect_checkpoints(d) for d in seed_dirs] if seed_dirs else None
    points = mean_over_seeds(seed_points) if seed_points else collect_checkpoints(out)
    if stats is None:
        stats = compute_verdicts(list(seed_dirs) if seed_dirs else [out], verdict_config_of(out))
    figs = out / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    lines = _header(out, stats)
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
