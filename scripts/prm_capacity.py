"""Can a verifier verify without the generator's likelihood, and is it the training or the capacity? From a prm run.

Trains process reward models without the SFT log-likelihood feature on the stage's own train solutions (the SFT
samples of the run's train problems, seed 70,000 as the stage draws them) and labels (the simulated annotator at
``--noise``, PRM800K's first-error convention), the last ``--val_problems`` problems' solutions a validation split:
each variant's held-out loss curve against the base-rate loss (always predicting the train labels' mean) and the
steps kept (lowest held-out loss). Variants differ in label count, training length, learning rate, depth
(``extra_layers``: new transformer layers on top of the backbone, starting as the identity; a verifier deeper than
its generator) and backbone (``sft``, or a causal-LM directory: e.g. a separately pretrained larger model of the
same world). Each is read on the run's ``prm/samples.jsonl`` (the first 8 pool samples of each held-out problem):
step AUC overall and by the kind of the first wrong segment (``error_kinds``), the within-problem AUC of its PRM-min
solution score (right against wrong answers of one problem), and best-of-8 accuracy by PRM-min and by the
verifier-weighted vote, beside majority vote and one random sample.

Variants are NAME:SOLUTIONS:STEPS:LR:EXTRA_LAYERS[:BACKBONE]. Writes ``DIR/prm_capacity.json`` (or ``--out``) and
prints the markdown table (``--table FILE`` prints it again from a written JSON). Usage:
``python scripts/prm_capacity.py DIR [--variants long:3600:1200:5e-4:0 ...] [--seeds 0 1]``; ``--table A.json B.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_VARIANTS = ("plain:3600:400:5e-4:0", "deeper:3600:400:5e-4:2")


def first_wrong_kinds(sols: list[Any], world: Any) -> list[str]:
    """Per labelled segment (up to the first wrong one) of each solution: right, arith, operand or answer."""
    from pipeline.stages.prm.labels import first_error
    from pipeline.world import analyze, parse_prompt
    from pipeline.world.tasks import apply_op

    kinds = []
    for s in sols:
        steps = analyze(s.response, parse_prompt(s.prompt, world), world).steps
        for j, ok in enumerate(first_error(s.truth)):
            if ok:
                kinds.append("right")
            elif j < len(steps):
                a, op, b, r = steps[j]
                kinds.append("operand" if apply_op(a, op, b) == r else "arith")
            else:
                kinds.append("answer")
    return kinds


def aucs_by_kind(reads: list[np.ndarray], sols: list[Any], kinds: list[str]) -> dict[str, float]:
    """Step AUC of ``reads`` (right vs wrong segments) overall and for each kind of wrong segment."""
    from pipeline.stages.prm.labels import auc, first_error

    sc = np.concatenate([np.asarray(p[: len(first_error(s.truth))], dtype=float) for p, s in zip(reads, sols)])
    k = np.array(kinds)
    out = {"all": auc(sc, k == "right")}
    for kind in ("arith", "operand", "answer"):
        sel = (k == "right") | (k == kind)
        out[kind] = auc(sc[sel], k[sel] == "right") if (k == kind).any() else float("nan")
    return out


def within_problem_auc(scores: np.ndarray, correct: np.ndarray) -> float:
    """P(a right solution's score > a wrong one's of the same problem), ties 1/2, over every such pair; (P, N)."""
    num = den = 0.0
    for sc, c in zip(scores, correct):
        r, w = sc[c == 1], sc[c == 0]
        num += sum((x > w).sum() + 0.5 * (x == w).sum() for x in r)
        den += len(r) * len(w)
    return float(num / den) if den else float("nan")


def selection_row(reads: list[np.ndarray], pool: list[Any], P: int, N: int) -> dict[str, float]:
    """Within-problem AUC of PRM-min, and best-of-N accuracy by PRM-min and by the weighted vote (full pool N)."""
    from pipeline.losses import bon_estimate
    from pipeline.stages.prm import selection as S

    sel = S.selector_scores(reads, pool, "prm_min").reshape(P, N)
    vals = S.values(pool, P, N)
    answers = [[s.answer for s in pool[p * N : (p + 1) * N]] for p in range(P)]
    vote = S.bon_table({"v": sel}, vals, answers, [N], 64, 0, vote=["v"])["v"][N]["accuracy"]
    return {
        "within_problem_auc": within_problem_auc(sel, vals["accuracy"]),
        "bon_min": float(np.mean([bon_estimate(sel[p], vals["accuracy"][p], N) for p in range(P)])),
        "bon_vote": float(vote.mean()),
    }


def load_run(run: Path) -> tuple[Any, Any, list[Any], list[Any], int, int]:
    """The run's world and context, the stage's train solutions, and the held-out samples (P problems x N)."""
    import yaml

    from pipeline.modeling import load_causal_lm, load_tokenizer
    from pipeline.runtime.config_io import from_dict
    from pipeline.runtime.context import RunContext
    from pipeline.stages.prm import pools as St
    from pipeline.stages.prm.prm_config import Config
    from pipeline.stages.world_setup import load_world
    from pipeline.world.world_config import WorldConfig

    raw = yaml.safe_load((run / "world" / "config.yaml").read_text())
    wc = from_dict(WorldConfig, raw.get("world", raw), where=str(run / "world" / "config.yaml"))
    world, ctx = load_world(run, wc), RunContext(out=run, world=wc)
    stage = yaml.safe_load((run / "prm" / "config.yaml").read_text())
    pc = from_dict(Config, stage.get("prm", stage), where=str(run / "prm" / "config.yaml"))
    tok, policy = load_tokenizer(run / "sft" / "model"), load_causal_lm(run / "sft" / "model")
    _, sols = St.train_solutions(policy, tok, world, pc, ctx)
    rows = [json.loads(x) for x in (run / "prm" / "samples.jsonl").read_text().splitlines()]
    pool = St.parse_solutions([r["prompt"] for r in rows], [r["response"] for r in rows], world, ctx)
    N = sum(r["prompt"] == rows[0]["prompt"] for r in rows)
    return world, pc, sols, pool, len(pool) // N, N


def train_variant(
    name: str, seed: int, v: list[str], sols: list[Any], pc: Any, run: Path, noise: float, eval_every: int
) -> tuple[Path, dict[str, Any]]:
    """Train one variant (NAME:SOLUTIONS:STEPS:LR:EXTRA[:BACKBONE]) at ``seed``; its directory and info row."""
    import dataclasses

    from pipeline.runtime.rundir import MetricsLog
    from pipeline.stages.prm import train as T

    n, steps, lr, extra = int(v[1]), int(v[2]), float(v[3]), int(v[4])
    backbone = v[5] if len(v) > 5 and v[5] != "sft" else str(run / "sft" / "model")
    cfg = dataclasses.replace(
        pc, ref_logprob=False, steps=steps, lr=lr, annotator_error_rate=noise, eval_every=eval_every
    )
    train, held = T.split_val(sols, cfg)
    data, info = T.plans(train[:n], [], cfg, seed)
    vdata, _ = T.plans(held, [], cfg, seed + 7919)
    t0 = time.perf_counter()
    model, tk, _, curve = T.fit(
        name,
        Path(backbone),
        data["prm"],
        cfg,
        MetricsLog(run / "prm_capacity" / "metrics.jsonl"),
        seed=seed,
        ref_logprob=False,
        extra_layers=extra,
        val=vdata["prm"],
        lr=lr,
    )
    d = run / "prm_capacity" / name
    model.save_pretrained(str(d))
    tk.save_pretrained(str(d))
    return d, {
        "solutions": info["prm"]["n_solutions"],
        "labels": info["prm"]["n_labels"],
        "steps": steps,
        "lr": lr,
        "extra_layers": extra,
        "backbone": backbone,
        "seed": seed,
        "label_noise": noise,
        "params": int(sum(p.numel() for p in model.parameters())),
        "train_s": round(time.perf_counter() - t0, 1),
        "steps_kept": curve["best_step"],
        "heldout_loss": curve["best_val_loss"],
        "base_rate_loss": curve["base_rate_loss"],
        "curve": {"step": curve["step"], "val_loss": curve["val_loss"], "train_loss": curve["train_loss"]},
    }


def table(report: dict[str, Any]) -> str:
    """The capacity table in markdown, from the JSON this script writes."""
    b = report["baselines"]
    lines = [
        f"Held-out: {report['heldout_problems']} problems x {report['samples_per_problem']} (the run's "
        f"samples.jsonl); one random sample {b['random']:.3f}, majority of {report['samples_per_problem']} "
        f"{b['majority']:.3f}; SFT log-likelihood step AUC {report['likelihood']['all']:.3f}",
        "",
        "| variant | seed | params | solutions | steps kept / max | lr | held-out loss | base-rate loss | "
        "step AUC | systematic | slip | operand | within-problem AUC | BoN min | BoN vote | train s |",
        "|---|" + "---|" * 15,
    ]
    for name, r in report["variants"].items():
        a = r["step_auc"]
        lines.append(
            f"| {name.split('@')[0]} | {r['seed']} | {r['params'] / 1e6:.2f}M | {r['solutions']} | "
            f"{r['steps_kept']} / {r['steps']} | {r['lr']:g} | {r['heldout_loss']:.4f} | "
            f"{r['base_rate_loss']:.4f} | {a['all']:.3f} | {a.get('systematic', float('nan')):.3f} | "
            f"{a.get('slip', float('nan')):.3f} | {a.get('operand', float('nan')):.3f} | "
            f"{r['within_problem_auc']:.3f} | {r['bon_min']:.3f} | {r['bon_vote']:.3f} | {r['train_s']} |"
        )
    lines += ["", "Mean over seeds:", ""]
    for base in dict.fromkeys(n.split("@")[0] for n in report["variants"]):
        rs = [r for n, r in report["variants"].items() if n.split("@")[0] == base]
        mean = {
            k: float(np.mean([r[k] for r in rs]))
            for k in ("heldout_loss", "base_rate_loss", "within_problem_auc", "bon_min", "bon_vote")
        }
        auc = float(np.mean([r["step_auc"]["all"] for r in rs]))
        lines.append(
            f"- {base} ({len(rs)} seeds): held-out loss {mean['heldout_loss']:.4f} (base rate "
            f"{mean['base_rate_loss']:.4f}), step AUC {auc:.3f}, within-problem AUC "
            f"{mean['within_problem_auc']:.3f}, best-of-N min {mean['bon_min']:.3f}, vote {mean['bon_vote']:.3f}"
        )
    lines += ["", "Held-out loss curves (step: loss):", ""]
    lines += [
        f"- {name}: " + ", ".join(f"{s}: {x:.3f}" for s, x in zip(r["curve"]["step"], r["curve"]["val_loss"]))
        for name, r in report["variants"].items()
    ]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path, nargs="?", help="a finished prm run (not with --table)")
    ap.add_argument("--variants", nargs="+", default=list(DEFAULT_VARIANTS))
    ap.add_argument("--noise", type=float, default=0.05, help="annotator error rate (the stage's)")
    ap.add_argument("--eval_every", type=int, default=100, help="held-out loss interval (steps)")
    ap.add_argument("--out", type=Path, default=None, help="the JSON written (default DIR/prm_capacity.json)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="head seeds (NAME@seedK each)")
    ap.add_argument(
        "--table",
        type=Path,
        nargs="+",
        default=None,
        help="print the table of written JSONs (their variants together) and exit",
    )
    ap.add_argument("--max_s", type=float, default=0.0, help="start no variant after this many seconds (0: no limit)")
    args = ap.parse_args()
    if args.table:
        reports = [json.loads(f.read_text()) for f in args.table]
        merged = reports[0] | {"variants": {k: v for r in reports for k, v in r["variants"].items()}}
        print(table(merged))
        return
    from pipeline.runtime.rundir import atomic_write_json
    from pipeline.stages.prm import selection as S
    from pipeline.stages.prm import train as T

    run = args.run_dir
    world, pc, sols, pool, P, N = load_run(run)
    vals = S.values(pool, P, N)
    answers = [[s.answer for s in pool[p * N : (p + 1) * N]] for p in range(P)]
    maj = S.bon_table({"majority": None}, vals, answers, [N], 64, 0)["majority"][N]["accuracy"]
    lik = T.segment_logliks(run / "sft" / "model", pool)
    report: dict[str, Any] = {
        "run_dir": str(run),
        "n_train_solutions": len(sols),
        "heldout_problems": P,
        "samples_per_problem": N,
        "likelihood": S.step_aucs({"likelihood": lik}, pool)["likelihood"]["by_kind"]
        | {"all": S.step_aucs({"likelihood": lik}, pool)["likelihood"]["auc"]},
        "baselines": {"random": float(vals["accuracy"].mean()), "majority": float(maj.mean())},
        "variants": {},
    }
    print(json.dumps(report["baselines"]), flush=True)
    t0 = time.perf_counter()
    for seed in args.seeds:  # seed-major: a time limit leaves every variant on the first seeds
        for v in [v.split(":") for v in args.variants]:
            name = f"{v[0]}@seed{seed}"
            if args.max_s and time.perf_counter() - t0 > args.max_s:
                print(f"{name}: not started (--max_s {args.max_s:g} s passed)", flush=True)
                report.setdefault("not_started", []).append(name)
                continue
            d, row = train_variant(name, seed, v, sols, pc, run, args.noise, args.eval_every)
            reads = T.score(d, world, pool)
            m = S.step_aucs({"v": reads}, pool)["v"]
            row |= {"step_auc": {"all": m["auc"]} | {k: x["auc"] for k, x in m["by_kind"].items()}}
            row |= selection_row(reads, pool, P, N)
            report["variants"][name] = row
            print(name, json.dumps({k: x for k, x in row.items() if k != "curve"}), flush=True)
            atomic_write_json(args.out or run / "prm_capacity.json", report)
    print(table(report))


if __name__ == "__main__":
    main()
