"""The report's verdict section (``verdict_lines``) and power table (``plan_rows``, ``power_lines``; also
``rlhf plan DIR``), rendered from ``pipeline.stats.verdicts.compute_verdicts``' output."""

from __future__ import annotations

from typing import Any

import numpy as np

from pipeline.report.cells import fmt
from pipeline.runtime.rundata import EVAL_PROMPTS_FILE
from pipeline.stats.inference import verdict_text
from pipeline.stats.intervals import stderr
from pipeline.stats.power import prompts_needed, seeds_needed

OUTCOME_TEXT = {"a_ahead": "**{a}** ahead", "b_ahead": "**{b}** ahead", "equivalent": "equivalent within ±{m}",
                "not_resolved": "not resolved at this sample size"}


def outcome_text(v: dict[str, Any]) -> str:
    """The verdict column: who is ahead, equivalent within the margin, or not resolved."""
    m = "-" if v.get("margin") is None else f"{v['margin']:.3f}"
    return OUTCOME_TEXT[v["outcome"]].format(a=v["a"], b=v["b"], m=m)


def _inference_text(stats: dict[str, Any]) -> str:
    cfg, k = stats["config"], stats["n_seeds"]
    if k == 1:
        return ("one seed: inference is conditional on this seed's upstream (world, SFT model, RM) and its training "
                "runs; prompt identities are resampled (Poisson cluster bootstrap, "
                f"{cfg['n_boot']} draws, the selection redone in every draw)")
    if cfg["seed_inference"] == "t":
        return (f"{k} seeds, a level of their own: a t interval over the per-seed differences ({k - 1} degrees of "
                "freedom), Bonferroni within each family")
    return (f"{k} seeds held fixed (conditional inference: about these seeds' upstreams, not about a new seed); "
            "prompt identities resampled within each seed")


def verdict_lines(stats: dict[str, Any]) -> list[str]:
    """The report's statistical section: how the prompts were split, how the verdicts were made (fixed before the
    data), the best checkpoints on the test prompts, the verdicts of each family with raw and adjusted intervals
    and minimum detectable differences, and the power table."""
    lines: list[str] = []
    vs = stats["verdicts"]
    cfg = stats["config"]
    if stats["missing_per_prompt"]:
        lines += [(f"- Not compared (no per-prompt evaluations of their checkpoints, `{EVAL_PROMPTS_FILE}`): "
                  f"{', '.join(stats['missing_per_prompt'])}."), ""]
    if not stats["best"]:
        return lines + ["- No method has per-prompt evaluations: no verdicts."]
    level = cfg["level"]
    margin = stats["margin"]
    fams = ", ".join(f"`{f}` ({n} verdicts)" for f, n in stats["families"].items())
    lines += ["How the verdicts are made (all fixed in the config's `verdicts` section, before the data):", "",
              ("- Prompts are split into *selection* and *test* sets by a hash of their identity (the expression of an "
              "arithmetic or belief prompt, the item of a request or fact prompt), so no test prompt shares its "
              "expression or item with a selection prompt. Each comparison uses the prompts both methods were "
              "evaluated on. A method's checkpoint is chosen on the selection prompts, within the KL budget, and "
              "scored on the test prompts."),
              f"- Seeds: {_inference_text(stats)}.",
              (f"- Families: {fams}. Within a family every interval is adjusted so that all its claims hold together "
              f"with probability {level:.0%} (bootstrap: a max-statistic simultaneous interval; t: Bonferroni). "
              "The raw (unadjusted) interval is shown beside it; only the adjusted one decides."),
              "- Outcomes: *a ahead* when the adjusted interval lies above 0, *b ahead* below 0, *equivalent within "
              "±m* when it lies inside [-m, m], else *not resolved*. The interval's side decides, never the point "
              "estimate." + (f" Equivalence margin m = {margin:.3f} gold: " + (
                  "the config's absolute margin." if cfg["equivalence_margin"] > 0 else
                  f"{cfg['equivalence_share']:g} x the SFT-to-best gain on the selection prompts.")
                  if margin is not None else " No equivalence margin (no SFT, or no gain over it): no equivalence "
                  "verdicts."),
              (f"- MDE: the minimum detectable difference, the true difference this family's test finds with "
              f"probability {cfg['power']:.0%}: (c + z) se, c the adjusted critical value."),
              ("- Chosen after seeing data in earlier runs (not fixed in advance): the evaluation schedule, the prompt "
              "and draw counts, the headline family and the equivalence margin, each stated with the runs it came "
              "from in the header of the run's config file; none of them from this run's data."), ""]
    if stats.get("headline_absent"):
        lines += [f"- Declared headline comparisons whose methods did not run: {', '.join(stats['headline_absent'])}.",
                  ""]
    first = next(iter(stats["best"].values()))[0]
    lines += [(f"Best checkpoints (first seed: {first['n_selection']} selection / {first['n_test']} test prompts of "
              "the method's own evaluation):"), "",
              "| method | chosen on selection (first seed) | gold on test | KL on test | gold on selection |",
              "|---|---|---|---|---|"]
    for m, rs in sorted(stats["best"].items()):
        g = np.mean([r["gold"] for r in rs])
        se = rs[0]["gold_stderr"] if len(rs) == 1 else stderr([r["gold"] for r in rs])
        lines.append(f"| {m} | {rs[0]['setting']} | {g:.3f} ± {fmt(se)} | {np.mean([r['kl'] for r in rs]):.2f} | "
                     f"{np.mean([r['selection_gold'] for r in rs]):.3f} |")
    for fam in stats["families"]:
        fv = [v for v in vs if v["family"] == fam]
        if not fv:
            continue
        lines += ["", f"**Family `{fam}`** ({len(fv)} verdicts, family-wise {level:.0%}):", "",
                  ("| a | b | KL budget | a: test gold (KL) | b: test gold (KL) | a - b | adjusted CI | raw CI | MDE | "
                  "test prompts | verdict |"), "|" + "---|" * 11]
        for v in fv:
            budget = "any" if v["kl_budget"] is None else f"{v['kl_budget']:g}"
            lines.append(f"| {v['a']} | {v['b']} | {budget} | {v['a_gold']:.3f} ({v['a_kl']:.2f}) | "
                         f"{v['b_gold']:.3f} ({v['b_kl']:.2f}) | {v['diff']:+.3f} | [{v['ci_low']:+.3f}, "
                         f"{v['ci_high']:+.3f}] | [{v['ci_low_raw']:+.3f}, {v['ci_high_raw']:+.3f}] | "
                         f"{fmt(v['mde'])} | {v['n_test']} | {outcome_text(v)} |")
    stated = [v for v in vs if v["outcome"] != "not_resolved"]
    lines += [""] + [f"- {verdict_text(v)}" for v in stated]
    lines += decisive_lines(vs, margin)
    if not stated:
        lines.append("- No comparison is resolved at this sample size.")
    lines += ["", "### Power: what would resolve the rest", ""] + power_lines(stats)
    return lines


def decisive(v: dict[str, Any], margin: float | None) -> bool:
    """Whether verdict ``v``'s adjusted interval is narrow enough to force an answer: half-width h <= m/2. Then
    an interval that covers 0 has |diff| <= h and lies inside [-2h, 2h], within [-m, m]: "equivalent"; one that
    does not cover 0 is "ahead". So such a verdict cannot end "not resolved", whatever the data."""
    if margin is None or not (np.isfinite(v["ci_low"]) and np.isfinite(v["ci_high"])):
        return False
    return (v["ci_high"] - v["ci_low"]) / 2 <= margin / 2


def decisive_lines(vs: list[dict[str, Any]], margin: float | None) -> list[str]:
    """One line on the headline family's design: each verdict's adjusted half-width against m/2."""
    head = [v for v in vs if v["family"] == "headline"]
    if not head or margin is None:
        return []
    parts = ", ".join(f"{v['a']}-{v['b']} {(v['ci_high'] - v['ci_low']) / 2:.3f}" for v in head)
    n_dec = sum(decisive(v, margin) for v in head)
    return [(f"- Decisive design check: an adjusted interval with half-width at most m/2 = {margin / 2:.3f} must end "
             "ahead or equivalent (covering 0 it lies inside ±2 x half-width <= ±m). Headline half-widths: "
             f"{parts}; {n_dec} of {len(head)} within m/2.")]


def plan_rows(stats: dict[str, Any], delta: float | None = None) -> list[dict[str, Any]]:
    """Per verdict of the first family (the headline when declared): its MDE, and the test prompts (same seeds)
    and seeds (t inference, from the spread of the per-seed differences; None with one seed) that would detect
    ``delta`` (default: the equivalence margin) at the run's own variance (``pipeline.stats.power.prompts_needed``,
    ``seeds_needed``)."""
    vs = stats["verdicts"]
    if not vs:
        return []
    fam = next(iter(stats["families"]))
    delta = delta if delta is not None else stats.get("margin")
    rows = []
    for v in (v for v in vs if v["family"] == fam):
        row = {"a": v["a"], "b": v["b"], "kl_budget": v["kl_budget"], "outcome": v["outcome"], "mde": v["mde"],
               "n_test": v["n_test"], "n_seeds": v["n_seeds"], "delta": delta, "test_prompts": None, "seeds": None}
        if delta and np.isfinite(v["mde"]):
            row["test_prompts"] = prompts_needed(v["n_test"], v["mde"], delta)
            if v["n_seeds"] >= 2:
                sd = float(np.std(v["per_seed_diff"], ddof=1))
                row["seeds"] = seeds_needed(sd, delta, v["family_size"], v["level"], v["power"]) if sd > 0 else 2
        rows.append(row)
    return rows


def power_lines(stats: dict[str, Any], delta: float | None = None) -> list[str]:
    """The power table of ``plan_rows`` as markdown (also ``rlhf plan DIR``)."""
    rows = plan_rows(stats, delta)
    if not rows or rows[0]["delta"] is None:
        return ["- No target difference (no equivalence margin): `rlhf plan DIR --diff X` states one."]
    d = rows[0]["delta"]
    out = [(f"To detect a difference of {d:.3f} gold (the equivalence margin unless `--diff` says otherwise) with "
           f"power {stats['config']['power']:.0%} at the family's level, from this run's own variance (square-root "
           "law in the test prompts; seeds from the spread of the per-seed differences):"), "",
           "| a | b | KL budget | verdict | MDE now | test prompts now | test prompts needed | seeds needed |",
           "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        budget = "any" if r["kl_budget"] is None else f"{r['kl_budget']:g}"
        seeds = ("unknown from one seed" if r["n_seeds"] < 2 else
                 "more than 1000" if r["seeds"] is None else str(r["seeds"]))
        out.append(f"| {r['a']} | {r['b']} | {budget} | {r['outcome']} | {fmt(r['mde'])} | {r['n_test']} | "
                   f"{r['test_prompts'] if r['test_prompts'] is not None else '-'} | {seeds} |")
    return out
