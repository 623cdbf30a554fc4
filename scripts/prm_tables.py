"""Markdown tables of a finished prm run: `python scripts/prm_tables.py DIR` (reads DIR/prm/results.json).

The pool's error kinds, step AUC by error kind per verifier (mean over seeds and per seed), best-of-N accuracy and
process correctness per selector, the verdicts, every seed's verifiers with their training curves (held-out loss
at each evaluation against the base-rate loss, the steps kept, the learning-rate search), and what each selector
selects.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

KINDS = (
    "all",
    "systematic",
    "slip",
    "operand",
    "answer",
    "injected",
    "injected_perturbed",
    "injected_swapped",
    "injected_skipped",
)
NS = (1, 4, 16, 64, 128, 256)


def f3(x: Any) -> str:
    return f"{x:.3f}" if isinstance(x, (int, float)) and math.isfinite(x) else ""


def kinds_table(r: dict[str, Any]) -> list[str]:
    out = [
        "| solutions | n | " + " | ".join(("none", "systematic", "slip", "operand", "answer")) + " |",
        "|---|---|---|---|---|---|---|",
    ]
    for key in ("pool_error_kinds", "train_error_kinds"):
        t = r[key]
        cells = [
            f"{t['first_error'].get(k, 0) / t['n']:.3f} (right {f3(t['right_answer_share'].get(k))})"
            for k in ("none", "systematic", "slip", "operand", "answer")
        ]
        out.append(f"| {key.split('_')[0]} | {t['n']} | " + " | ".join(cells) + " |")
    if r.get("injected_kinds"):
        out += ["", "Injected: " + ", ".join(f"{k} {v}" for k, v in r["injected_kinds"]["first_error"].items())]
    return out


def auc_table(r: dict[str, Any]) -> list[str]:
    cols = [k for k in KINDS if any(k in v for v in r["step_auc"].values())]
    out = ["| verifier | " + " | ".join(cols) + " | systematic per seed |", "|---|" + "---|" * (len(cols) + 1)]
    for name, a in r["step_auc"].items():
        per = r["step_auc_detail"][name]["by_kind_per_seed"].get("systematic", [])
        out.append(f"| {name} | " + " | ".join(f3(a.get(k)) for k in cols) + f" | {', '.join(map(f3, per))} |")
    n_err = next(iter(r["step_auc_detail"].values()))["n_errors"]
    return out + ["", "First wrong segments by kind (first seed): " + ", ".join(f"{k} {v}" for k, v in n_err.items())]


def bon_table(r: dict[str, Any], key: str) -> list[str]:
    ns = [n for n in NS if n in r["ns"]]
    out = [f"| selector ({key}) | " + " | ".join(f"N={n}" for n in ns) + " |", "|---|" + "---|" * len(ns)]
    for name in dict.fromkeys(x["name"] for x in r["bon"]):
        rows = {x["n"]: x for x in r["bon"] if x["name"] == name}
        cells = []
        for n in ns:
            x = rows.get(n)
            if x is None:
                cells.append("")
            elif x["n_seeds"] > 1 and math.isfinite(x[f"{key}_ci_low"]):
                cells.append(f"{x[key]:.3f} [{x[f'{key}_ci_low']:.3f}, {x[f'{key}_ci_high']:.3f}]")
            else:
                cells.append(f"{x[key]:.3f}")
        out.append(f"| {name} | " + " | ".join(cells) + " |")
    return out


def verdict_lines(r: dict[str, Any]) -> list[str]:
    return [
        f"- {v['metric']} at N = {v['n']}, {v['a']} - {v['b']}: {v['diff']:+.3f} [{v['ci_low']:+.3f}, "
        f"{v['ci_high']:+.3f}] ({v['inference']}, family of {v['family_size']}): {v['outcome']}; per seed "
        + ", ".join(f"{d:+.3f}" for d in v["per_seed_diff"])
        for v in r["verdicts"]
    ]


def training_table(r: dict[str, Any]) -> list[str]:
    out = [
        "| seed | model | feature | lr | steps kept / max | held-out loss | base-rate loss | curve (step: val) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for seed, models in r["models_by_seed"].items():
        for name, m in models.items():
            c = m.get("curve") or {}
            if not c.get("val_loss"):
                continue
            pts = ", ".join(f"{s}: {v:.3f}" for s, v in zip(c["step"], c["val_loss"]))
            out.append(
                f"| {seed} | {name} | {m['ref_logprob']} | {m['lr']:g} | {m['steps']} / {m['max_steps']} | "
                f"{c['best_val_loss']:.4f} | {c['base_rate_loss']:.4f} | {pts} |"
            )
            for lr, cs in (m.get("lr_search") or {}).items():
                out.append(
                    f"| {seed} | {name} (lr search) | | {lr} | {cs['best_step']} | {cs['best_val_loss']:.4f} "
                    f"| {cs['base_rate_loss']:.4f} | " + ", ".join(f"{v:.3f}" for v in cs["val_loss"]) + " |"
                )
    return out


def shape_table(r: dict[str, Any]) -> list[str]:
    out = [
        "| selector | steps written | needed | selected short | pool short | top tied |",
        "|---|---|---|---|---|---|",
    ]
    for k, v in r["selected_shape"].items():
        out.append(
            f"| {k} | {v['written']:.2f} | {v['needed']:.2f} | {v['short']:.3f} | {v['pool_short']:.3f} | "
            f"{v['top_tied_in_pool']:.3f} |"
        )
    return out


def budget_table(r: dict[str, Any]) -> list[str]:
    rows = r.get("label_budget_summary") or []
    if not rows:
        return ["(no label-budget curve in this config)"]
    out = [
        f"best-of-{rows[0]['n']} on {rows[0]['n_problems']} problems; mean over seeds, 95% t over seeds",
        "",
        "| verifier | labelled solutions | labels | seeds | accuracy | per seed | process_correct | per seed |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for x in rows:
        out.append(
            f"| {x['name']} | {x['n_solutions']} | {x['n_labels']} | {x['n_seeds']} | {f3(x['accuracy'])} "
            f"[{f3(x['accuracy_ci_low'])}, {f3(x['accuracy_ci_high'])}] | "
            + ", ".join(f"{v:.3f}" for v in x["accuracy_per_seed"])
            + f" | {f3(x['process_correct'])} | "
            + ", ".join(f"{v:.3f}" for v in x["process_correct_per_seed"])
            + " |"
        )
    return out


def ppo_table(r: dict[str, Any]) -> list[str]:
    rows = r.get("ppo_summary") or []
    if not rows:
        return ["(no PPO reward forms in this config)"]
    out = [
        "| form | seeds | gold (95% t over seeds) | per seed | accuracy | process_correct | KL |",
        "|---|---|---|---|---|---|---|",
    ]
    for x in rows:
        out.append(
            f"| {x['reward']} | {x['n_seeds']} | {f3(x['gold'])} [{f3(x['gold_ci_low'])}, {f3(x['gold_ci_high'])}]"
            " | "
            + ", ".join(f"{v:.3f}" for v in x["gold_per_seed"])
            + f" | {f3(x['accuracy'])} | {f3(x['process_correct'])} | {x['kl']:.2f} |"
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    r = json.loads((ap.parse_args().run_dir / "prm" / "results.json").read_text())
    print(
        f"SFT pool: accuracy {r['sft_accuracy']:.3f}, valid {r['sft_process_correct']:.3f}, right answer wrong "
        f"process {r['right_answer_wrong_process']:.3f}; timings {r['timings']}\n"
    )
    parts = [
        ("First wrong segment by kind (share of solutions; right-answer share of each)", kinds_table(r)),
        ("Step AUC by error kind (mean over seeds)", auc_table(r)),
        ("Best-of-N accuracy", bon_table(r, "accuracy")),
        ("Best-of-N process_correct", bon_table(r, "process_correct")),
        ("Verdicts", verdict_lines(r)),
        ("Training", training_table(r)),
        (f"What best-of-{next(iter(r['selected_shape'].values()))['n']} selects (sub-pool)", shape_table(r)),
        ("Label budget", budget_table(r)),
        ("PPO reward forms", ppo_table(r)),
    ]
    for title, lines in parts:
        print(f"### {title}\n\n" + "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
