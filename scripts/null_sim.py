"""The verdicts' null simulation (issue 30): family-wise false-resolution rates of two identical methods, the old
method (``paired_bootstrap``: 95% per verdict, seeds resampled) against the new one (joint draws, seeds as a level,
one correction per family), for k = 1, 3, 5 seeds. ``pipeline.stats.power.null_simulation`` documents the model.

    .venv/bin/python scripts/null_sim.py [--reps 400] [--out null_sim.json]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from pipeline.stats.power import null_simulation


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=400)
    ap.add_argument("--out", default="")
    args = ap.parse_args()
    rows = []
    print("| seeds | old | new | simulation sd (at 5%) |\n|---|---|---|---|")
    for k in (1, 3, 5):
        old, new = null_simulation(k, "old", reps=args.reps), null_simulation(k, "new", reps=args.reps)
        sd = float(np.sqrt(0.05 * 0.95 / args.reps))
        rows.append({"seeds": k, "old": old, "new": new, "reps": args.reps})
        print(f"| {k} | {old:.3f} | {new:.3f} | {sd:.3f} |", flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
