"""Can a reward model of this size learn to check the arithmetic at all? A capacity probe.

    python scripts/probe_rm_correctness.py --out DIR [--pairs 2000] [--steps 900] [--poolings last,mean,mean+ref]

Reads a run directory with finished `world`, `sft` and `prefs` stages. Builds ``--pairs`` clean
minimal pairs on *train* arithmetic prompts (the ideal worked solution vs the same with one wrong
step, carried into the answer), trains one RM per pooling from the SFT model on them with the
`rm` stage's loop (``mean+ref``: mean pooling with the reference log-prob feature), and scores
the held-out correctness pairs of ``DIR/prefs/correctness`` (held-out expressions). The pairs are labelled by
construction, i.e. with gold's knowledge: this measures what the architecture can learn, it is not a training signal
for the pipeline.
Writes ``DIR/probe_rm_correctness.json``.
"""

from __future__ import annotations

import argparse
import random
import sys
import time
from pathlib import Path

import numpy as np

from pipeline.reward_models import POOLINGS, raw_scores
from pipeline.run import load_config
from pipeline.runtime.rundir import atomic_write_json, require_done
from pipeline.stages.prefs import correctness_pairs
from pipeline.stages.rm import RMSpec, fit_reward_model, init_reward_model
from pipeline.stages.world_setup import load_prompts, load_world
from pipeline.world import parse_prompt


def clean_pairs(out: Path, n: int, seed: int) -> list[dict[str, str]]:
    """``n`` minimal correctness pairs on train arithmetic prompts (with repeats of prompts)."""
    rc = load_config(out / "world" / "config.yaml")
    world = load_world(out, rc.world)
    arith = [p for p in load_prompts(out, "train") if parse_prompt(p, world).family == "arith"]
    rng = random.Random(seed)
    rows: list[dict[str, str]] = []
    while len(rows) < n:
        rows += correctness_pairs([rng.choice(arith) for _ in range(n)], world, rng.randrange(2**31))
    return rows[:n]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="run directory with world, sft and prefs done")
    ap.add_argument("--pairs", type=int, default=2000, help="clean training pairs")
    ap.add_argument("--steps", type=int, default=900, help="optimizer steps per RM (batch 32)")
    ap.add_argument("--poolings", default="last,mean", help=f"comma-separated, from {POOLINGS} and mean+ref")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    out = Path(args.out)
    poolings = args.poolings.split(",")
    try:
        for stage in ("world", "sft", "prefs"):
            require_done(out / stage, stage)
        specs = [RMSpec(name=f"probe_{p.replace('+', '_')}", steps=args.steps, pooling=p.removesuffix("+ref"),
                        ref_logprob=p.endswith("+ref"), seed=args.seed) for p in poolings]
        if args.pairs < 1:
            raise ValueError("--pairs must be >= 1")
    except (FileNotFoundError, ValueError) as e:
        print(f"probe_rm_correctness: error: {e}", file=sys.stderr)
        return 2
    from datasets import Dataset, load_from_disk

    data = Dataset.from_list(clean_pairs(out, args.pairs, args.seed))
    held = load_from_disk(str(out / "prefs" / "correctness"))
    results = {"pairs": args.pairs, "steps": args.steps, "batch_size": specs[0].batch_size,
               "n_heldout_pairs": len(held), "models": {}}
    for name, spec in zip(poolings, specs):
        t0 = time.time()
        tokenizer, model, feature = init_reward_model(out / "sft" / "model", spec)
        loss = fit_reward_model(model, tokenizer, data, spec, feature=feature)
        p = list(held["prompt"])
        a = raw_scores(model, tokenizer, p, list(held["chosen"]), pooling=spec.pooling, feature=feature)
        b = raw_scores(model, tokenizer, p, list(held["rejected"]), pooling=spec.pooling, feature=feature)
        results["models"][name] = {"acc_correctness_pairs": float(np.mean(a > b)), "final_loss": loss,
                                   "seconds": round(time.time() - t0, 1)}
        print(f"{name}: held-out correctness-pair accuracy {np.mean(a > b):.3f} "
              f"(train loss {loss:.3f}, {time.time() - t0:.0f} s)")
    atomic_write_json(out / "probe_rm_correctness.json", results)
    print(f"wrote {out / 'probe_rm_correctness.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
