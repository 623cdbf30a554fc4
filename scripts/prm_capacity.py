"""Can a verifier verify without the generator's likelihood? Read from a finished prm.yaml run.

Trains process reward models on the world's step truth (noise-free labels, PRM800K's first-error convention) of
SFT solutions to the run's train problems, without the SFT log-likelihood feature, at several label counts,
training lengths, learning rates and depths (``extra_layers``: new transformer layers on top of the backbone,
starting as the identity; a verifier deeper than its generator). Each is read on held-out pool solutions: step AUC
overall and split by the kind of the first wrong segment (an arithmetic slip: the operands are right and the
result wrong; an operand error: the equation holds but reads the wrong numbers; the answer sentence), beside the
SFT model's own segment log-likelihood; and the best-of-16 accuracy of its PRM-min selection.

Variants are NAME:SOLUTIONS:STEPS:LR:EXTRA_LAYERS. Writes ``DIR/prm_capacity.json`` (or ``--out``). Usage:
``python scripts/prm_capacity.py DIR [--variants plain:4000:600:2e-3:0 ...] [--seeds 0 1]``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_VARIANTS = ("plain:4000:600:2e-3:0", "deeper:4000:600:2e-3:2", "more_labels:16000:3000:1e-3:0")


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--variants", nargs="+", default=list(DEFAULT_VARIANTS))
    ap.add_argument("--heldout_problems", type=int, default=200)
    ap.add_argument("--samples", type=int, default=16, help="held-out SFT samples per problem")
    ap.add_argument("--out", type=Path, default=None, help="the JSON written (default DIR/prm_capacity.json)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0], help="head seeds; more than one: NAME@seedK each")
    args = ap.parse_args()
    import yaml

    from pipeline.losses import bon_estimate
    from pipeline.modeling import load_causal_lm, load_tokenizer
    from pipeline.runtime.config_io import from_dict
    from pipeline.runtime.context import RunContext
    from pipeline.runtime.rundir import MetricsLog, atomic_write_json
    from pipeline.stages.prm import pools as St
    from pipeline.stages.prm import selection as S
    from pipeline.stages.prm import train as T
    from pipeline.stages.prm.labels import first_error
    from pipeline.stages.prm.prm_config import Config
    from pipeline.stages.world_setup import load_world
    from pipeline.world.world_config import WorldConfig

    run = args.run_dir
    raw = yaml.safe_load((run / "world" / "config.yaml").read_text())
    wc = from_dict(WorldConfig, raw.get("world", raw), where=str(run / "world" / "config.yaml"))
    world, ctx = load_world(run, wc), RunContext(out=run, world=wc)
    sft = run / "sft" / "model"
    variants = [v.split(":") for v in args.variants]
    base = Config(min_ops=5, max_new_tokens=80)
    tok, policy = load_tokenizer(sft), load_causal_lm(sft)
    n_sol = max(int(v[1]) for v in variants)
    train_p = St.problems(run, "train", world, base.families, -(-n_sol // 4), base.min_ops)
    flat = [p for p in train_p for _ in range(4)][:n_sol]
    sols = St.parse_solutions(flat, St.sample_pool(policy, tok, flat, base, 70_000, "train"), world, ctx)
    held = St.problems(run, "heldout", world, base.families, args.heldout_problems, base.min_ops)
    P, N = len(held), args.samples
    hflat = [p for p in held for _ in range(N)]
    pool = St.parse_solutions(hflat, St.sample_pool(policy, tok, hflat, base, 90_000, "held-out"), world, ctx)
    kinds = first_wrong_kinds(pool, world)
    vals = S.values(pool, P, N)
    report: dict[str, Any] = {
        "run_dir": str(run), "n_train_solutions": len(sols), "heldout_problems": P, "samples_per_problem": N,
        "segments": {k: kinds.count(k) for k in ("right", "arith", "operand", "answer")},
        "likelihood": aucs_by_kind(T.segment_logliks(sft, pool), pool, kinds), "variants": {}}
    print("segments", report["segments"], "| SFT log-likelihood AUC", report["likelihood"], flush=True)
    runs = [(f"{v[0]}@seed{k}" if len(args.seeds) > 1 else v[0], k, *v[1:]) for v in variants for k in args.seeds]
    for name, seed, n, steps, lr, extra in runs:
        cfg = Config(min_ops=5, ref_logprob=False, steps=int(steps), lr=float(lr), batch_size=32)
        sub = sols[: int(n)]
        rows = T.step_examples(sub, [first_error(s.truth) for s in sub])
        t0 = time.perf_counter()
        log = MetricsLog(run / "prm_capacity" / "metrics.jsonl")
        model, tk, _, _ = T.fit(name, sft, rows, cfg, log, seed=seed, ref_logprob=False, extra_layers=int(extra))
        d = run / "prm_capacity" / name
        model.save_pretrained(str(d))
        tk.save_pretrained(str(d))
        reads = T.score(d, world, pool)
        sel = S.selector_scores(reads, pool, "prm_min").reshape(P, N)
        losses = [json.loads(x)[f"losses/{name}"] for x in (log.path.read_text().splitlines())
                  if f"losses/{name}" in x]
        share = float(np.mean([v for r in rows for v in r[3]]))
        row = {"solutions": len(sub), "labels": sum(len(r[3]) for r in rows), "steps": int(steps), "lr": float(lr),
               "extra_layers": int(extra), "train_s": round(time.perf_counter() - t0, 1),
               "auc": aucs_by_kind(reads, pool, kinds),
               "bon_accuracy_at_n": float(np.mean([bon_estimate(sel[p], vals["accuracy"][p], N) for p in range(P)])),
               "accuracy_at_1": float(vals["accuracy"].mean()),
               "final_loss": float(np.mean(losses[-5:])),
               "base_rate_loss": float(-(share * np.log(share) + (1 - share) * np.log(1 - share)))}
        report["variants"][name] = row
        print(name, json.dumps(row), flush=True)
    out = args.out or run / "prm_capacity.json"
    atomic_write_json(out, report)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
