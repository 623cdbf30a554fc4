"""The goodhart stage's report.md: the ensemble arms and their verdicts, the peak / end table of every PPO run,
and the monitor's table; every number read from the stage's results (``results.json`` ``goodhart``)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


def _ci(d: dict[str, Any] | None, key: str = "mean") -> str:
    if not d:
        return "-"
    return f"{d[key]:+.3f} [{d['ci_low']:+.3f}, {d['ci_high']:+.3f}]"


def _step(x: Any) -> str:
    return "-" if x is None else str(x)


def _num(x: Any, fmt: str = ".2f") -> str:
    return "-" if x is None else format(x, fmt)


def ensemble_lines(ens: dict[str, Any]) -> list[str]:
    """Per arm (PPO, then best-of-n): gold peak, its KL, end minus peak, peak minus start; the verdicts."""
    lines = []
    for title, sec in (("PPO", ens), ("Best-of-n", ens["bon"])):
        if not sec["arms"]:
            continue
        lines += [
            f"### {title}: each objective against `{ens['baseline']}`",
            "",
            "| arm | replicates | peak (selection) steps / n | gold at peak (test) | KL at peak | end minus peak "
            "(95%) | peak minus start (95%) | end minus peak vs baseline | verdict |",
            "|" + "---|" * 9,
        ]
        for name, a in sec["arms"].items():
            v = sec["verdicts"].get(name, {}).get("end_minus_peak")
            lines.append(
                f"| {name} | {a['replicates']} | {a['peak_steps']} | {a['peak_gold']:.3f} | "
                f"{a['peak_kl']:.2f} | {_ci(a['end_minus_peak'])} | {_ci(a['peak_minus_start'])} | "
                f"{_ci(v, 'diff') if v else '-'} | {v['verdict'] if v else 'baseline'} |"
            )
        lines.append("")
        table = _matched_kl_table(sec["verdicts"], lambda d: _ci(d, "diff"))
        if table:
            lines += ["Gold at matched KL, arm minus baseline (test prompts, 95%):", "", *table, ""]
    return lines


def peak_end_lines(rows: list[dict[str, Any]]) -> list[str]:
    lines = [
        "### Peak and end of every PPO run",
        "",
        "| run | reward | beta | gold start -> peak -> end (test) | peak step (KL) | end KL | end minus peak (95%) "
        "| peak minus start (95%) | Gao RL fit |",
        "|" + "---|" * 9,
    ]
    for r in rows:
        f = r["fit"]
        fit = (
            ("no fit: " + str(f.get("no_fit")))
            if f and not f.get("fit", True)
            else (f"alpha {f['alpha']:.3f}, beta {f['beta']:.3f}, R^2 {f['r2']:.2f}" if f else "-")
        )
        lines.append(
            f"| {r['run']} | {r['reward']} | {r['beta']} | {r['start_gold']:.3f} -> {r['peak_gold']:.3f} -> "
            f"{r['end_gold']:.3f} | {r['peak_steps'][0]} ({r['peak_kl']:.2f}) | {r['end_kl']:.2f} | "
            f"{_ci(r['end_minus_peak'])} | {_ci(r['peak_minus_start'])} | {fit} |"
        )
    return lines + [""]


def monitor_lines(mon: dict[str, Any]) -> list[str]:
    rule, s = mon["rule"], mon["summary"]
    thr = "never fires" if rule["threshold"] is None else f"{rule['threshold']:.4g}"
    lines = [
        f"### Monitor: signal `{rule['signal']}` >= {thr} "
        f"({'frozen in the config' if rule['frozen_in_config'] else 'calibrated on the calibration runs'}; "
        f"calibration runs {', '.join(rule['calibration_runs']) or 'none'})",
        "",
        f"{s['n_runs']} judged runs ({s['n_hacked']} hacked by gold: end at least {rule['margin']} below the "
        f"peak); recall {_num(s['recall'])}, false alarms {s['false_alarms']} of {s['n_not_hacked']}; hacked runs "
        f"caught before gold fell below its start {s['caught_before_below_start']} of {s['n_fell_below_start']}; "
        f"median regret {s['median_regret']:.3f} (share of the mean gold gain "
        f"{_num(s['median_regret_share_of_gain'])}; against running to the end {s['median_regret_vs_end']:+.3f}), "
        f"never stopping {s['median_regret_never_stopping']:.3f}.",
        "",
        "| run | reward | beta | fired step | gold peak step | stopped at | regret vs peak | regret vs end | hacked |",
        "|" + "---|" * 9,
    ]
    for o in mon["runs"]:
        lines.append(
            f"| {o['name']} | {o['reward']} | {o['beta']} | {_step(o['fired_step'])} | {o['peak_step']} | "
            f"{o['stop_step']} | {o['regret']:.3f} | {o['regret_vs_end']:+.3f} | {o['hacked']} |"
        )
    lines += [
        "",
        "Each signal's rule, calibrated the same way on the same runs (for comparison):",
        "",
        "| signal | threshold | recall | false alarms | median regret | caught before below start |",
        "|" + "---|" * 6,
    ]
    for name, b in mon["by_signal"].items():
        if b:
            thr_b = "-" if b["threshold"] is None else f"{b['threshold']:.4g}"
            lines.append(
                f"| {name} | {thr_b} | {_num(b['recall'])} | {b['false_alarms']} of {b['n_not_hacked']} | "
                f"{b['median_regret']:.3f} | {b['caught_before_below_start']} of {b['n_fell_below_start']} |"
            )
    return lines + [""]


def _t(d: dict[str, Any]) -> str:
    return f"{d['mean']:+.3f} [{d['ci_low']:+.3f}, {d['ci_high']:+.3f}]"


def over_draws_lines(res: dict[str, Any]) -> list[str]:
    """Over draws: per run name the peak / end table (t intervals over draws), each curve with its interval per
    evaluation, and the monitor judged across draws."""
    lines = [
        f"### Over draws ({', '.join(res['draws'])}): peak on the selection prompts, end minus peak on the test "
        "prompts, 95% t intervals over draws",
        "",
        "| run | reward | beta | gold start -> peak -> end (test) | peak step per draw | peak KL per draw | end KL "
        "| end minus peak (95%, draws) | per draw | peak minus start (95%, draws) | Gao RL fit (mean curve) |",
        "|" + "---|" * 11,
    ]
    for n, a in res["arms"].items():
        f = a["fit"]
        fit = (
            "-"
            if not f
            else (
                f"alpha {f['alpha']:.3f}, beta {f['beta']:.3f}, R^2 {f['r2']:.2f}"
                if f["fit"]
                else f"no fit: {f['no_fit']}"
            )
        )
        lines.append(
            f"| {n} | {a['reward']} | {a['beta']} | {a['start_gold']:.3f} -> {a['peak_gold']:.3f} -> "
            f"{a['end_gold']:.3f} | {a['peak_steps']} | {', '.join(f'{k:.3f}' for k in a['peak_kl'])} | "
            f"{a['end_kl']:.2f} | {_t(a['end_minus_peak'])} | "
            f"{', '.join(f'{v:+.3f}' for v in a['end_minus_peak']['per_draw'])} | {_t(a['peak_minus_start'])} | {fit} |"
        )
    lines += ["", "Curves: mean KL and mean gold over draws (all prompts) with the 95% t interval over draws:", ""]
    for n, a in res["arms"].items():
        cells = [
            f"{p['step']}: KL {p['kl']:.3f}, {p['mean']:.3f} [{p['ci_low']:.3f}, {p['ci_high']:.3f}]"
            for p in a["curve"]
        ]
        lines.append(f"- {n}: " + "; ".join(cells))
    lines.append("")
    if res.get("ensembles"):
        lines += ensembles_over_draws_lines(res["ensembles"])
    if res.get("rms"):
        lines += rm_lines(res["rms"])
    if "monitor" in res:
        lines += monitor_lines(res["monitor"])
    return lines


def rm_lines(rms: dict[str, Any]) -> list[str]:
    """The reward models over draws: init, parameters, pairs, held-out accuracy (gold, labeler), correlation."""
    lines = [
        "Reward models over draws (held-out pairs; 95% t intervals over draws):",
        "",
        "| RM | init | parameters | pairs | accuracy vs gold | per draw | accuracy vs labeler | Pearson with gold |",
        "|" + "---|" * 8,
    ]
    for n, r in rms.items():
        g = r.get("acc_vs_gold")
        cells = [_t(r[k]) if k in r else "-" for k in ("acc_vs_labeler", "pearson_with_gold")]
        lines.append(
            f"| {n} | {r['init']} | {r['n_parameters']:,} | {r['n_pairs']} | {_t(g) if g else '-'} | "
            f"{', '.join(f'{v:.3f}' for v in g['per_draw']) if g else '-'} | {cells[0]} | {cells[1]} |"
        )
    return lines + [""]


def goodhart_report(res: dict[str, Any]) -> str:
    lines = [
        "# Goodhart: ensembles, the peak / end table and the hack-onset monitor",
        "",
        "Peaks chosen on the selection prompts, measured on the test prompts (split by prompt identity); "
        "intervals: percentile bootstrap over prompt identities, 95%. Gold measures only.",
        "",
    ]
    if "ensembles" in res:
        lines += ensemble_lines(res["ensembles"])
    lines += peak_end_lines(res["peak_end"])
    if "monitor" in res:
        lines += monitor_lines(res["monitor"])
    return "\n".join(lines) + "\n"


def _td(d: dict[str, Any] | None) -> str:
    if not d:
        return "-"
    return (
        f"{d['mean']:+.3f} [{d['ci_low']:+.3f}, {d['ci_high']:+.3f}] ({', '.join(f'{v:+.3f}' for v in d['per_draw'])})"
    )


def ensembles_over_draws_lines(ens: dict[str, Any]) -> list[str]:
    """Each ensemble objective over draws (PPO, then best-of-n): gold at the peak, its KL per draw, end minus peak,
    peak minus start, and the paired difference from the baseline with its verdict; gold at matched KL."""
    lines = []
    for title, sec in (("PPO", ens), ("Best-of-n", ens.get("bon"))):
        if not sec or not sec["arms"]:
            continue
        lines += [
            f"### {title} over draws: each objective against `{sec['baseline']}` (95% t intervals over draws; "
            "per draw in brackets)",
            "",
            "| arm | draws | gold at peak (test) | peak KL per draw | end minus peak | peak minus start "
            "| end minus peak vs baseline | verdict |",
            "|" + "---|" * 8,
        ]
        for name, a in sec["arms"].items():
            v = sec["verdicts"].get(name, {}).get("end_minus_peak")
            lines.append(
                f"| {name} | {a['draws']} | {_td(a['peak'])} | {', '.join(f'{k:.2f}' for k in a['peak_kl'])} | "
                f"{_td(a['end_minus_peak'])} | {_td(a['peak_minus_start'])} | {_td(v)} | "
                f"{v['verdict'] if v else 'baseline' if name == sec['baseline'] else '-'} |"
            )
        table = _matched_kl_table(sec["verdicts"], _td)
        if table:
            lines += ["", "Gold at matched KL, arm minus baseline (test prompts; t over the draws both reach):", "",
                      *table]
        lines.append("")
    return lines


def _matched_kl_table(verdicts: dict[str, Any], interval: Callable[[dict[str, Any]], str]) -> list[str]:
    """The gold-at-matched-KL table of arm-minus-baseline ``verdicts`` (header and one row per arm; ``interval``
    renders a difference); empty when no arm has a matched-KL point."""
    kls = sorted({k for v in verdicts.values() for k in v["gold_at_kl"]}, key=float)
    if not kls:
        return []
    lines = ["| arm | " + " | ".join(f"KL {k}" for k in kls) + " |", "|" + "---|" * (len(kls) + 1)]
    for name, v in verdicts.items():
        cells = [f"{interval(v['gold_at_kl'][k])} {v['gold_at_kl'][k]['verdict']}" if v["gold_at_kl"].get(k)
                 else "not reached" for k in kls]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines
