"""Why a verifier with step AUC above 0.6 selects below N = 1: `python scripts/prm_selection_probe.py DIR [--seed K]`.

Reads a finished prm run's ``samples.jsonl`` (the first 8 pool samples of each held-out problem) with the seed's
no-feature PRM and ORM and the PRM with the feature, and prints per verifier: the within-problem AUC of its solution
score (right against wrong answers, every pair of one problem), how often a right solution's min falls on its
answer segment and a wrong one's on its first error, the distinct right and wrong texts per problem, and the mean
read on right step and answer segments.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    import yaml

    from pipeline.runtime.config_io import from_dict
    from pipeline.runtime.context import RunContext
    from pipeline.stages.prm import selection as S
    from pipeline.stages.prm.pools import parse_solutions
    from pipeline.stages.prm.train import score
    from pipeline.stages.world_setup import load_world
    from pipeline.world.world_config import WorldConfig

    run = args.run_dir
    raw = yaml.safe_load((run / "world" / "config.yaml").read_text())
    wc = from_dict(WorldConfig, raw.get("world", raw), where=str(run / "world" / "config.yaml"))
    world, ctx = load_world(run, wc), RunContext(out=run, world=wc)
    rows = [json.loads(x) for x in (run / "prm" / "samples.jsonl").read_text().splitlines()]
    sols = parse_solutions([r["prompt"] for r in rows], [r["response"] for r in rows], world, ctx)
    P = len(sols) // 8
    c = np.array([s.correct for s in sols]).reshape(P, 8)
    texts = np.array([s.response for s in sols], dtype=object).reshape(P, 8)
    right_texts = np.mean([len(set(texts[p][c[p] == 1])) for p in range(P) if c[p].any()])
    wrong_texts = np.mean([len(set(texts[p][c[p] == 0])) for p in range(P) if (c[p] == 0).any()])
    print(f"{P} problems x 8; distinct texts per problem: right {right_texts:.2f}, wrong {wrong_texts:.2f}")
    for m in ("prm_nolik", "orm_nolik", "prm"):
        reads = score(run / "prm" / f"seed-{args.seed}" / m, world, sols)
        sc = S.selector_scores(reads, sols, "orm_min" if m.startswith("orm") else "prm_min").reshape(P, 8)
        num = den = 0.0
        for p in range(P):
            r, w = sc[p][c[p] == 1], sc[p][c[p] == 0]
            num += sum((x > w).sum() + 0.5 * (x == w).sum() for x in r)
            den += len(r) * len(w)
        at_answer = np.mean(
            [np.argmin(x[: len(s.ends)]) == len(s.ends) - 1 for x, s in zip(reads, sols) if s.correct == 1 and s.ends]
        )
        at_first = np.mean(
            [
                np.argmin(x[: len(s.ends)]) == s.truth.index(False)
                for x, s in zip(reads, sols)
                if s.correct == 0 and s.ends and not all(s.truth)
            ]
        )
        steps, answers = [], []
        for x, s in zip(reads, sols):
            for j, t in enumerate(s.truth):
                if not t:
                    break
                (answers if s.answer_seg and j == len(s.ends) - 1 else steps).append(x[j])
        print(
            f"{m}: within-problem solution AUC {num / den:.3f}; min on the answer (right solutions) "
            f"{at_answer:.3f}; min on the first error (wrong solutions) {at_first:.3f}; mean read on right steps "
            f"{np.mean(steps):.3f}, right answers {np.mean(answers):.3f}"
        )


if __name__ == "__main__":
    main()
