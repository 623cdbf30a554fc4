"""The verdicts' null simulation: family-wise false-resolution rates of two identical methods, the old method
(``paired_bootstrap``: 95% per verdict, seeds resampled) against the new one (joint draws, seeds as a level, one
correction per family), for k = 1, 3, 5 seeds (``pipeline.stats.power.null_simulation`` documents the model); with
``--draws``, the calibration with between-draw variance in every draw: false "ahead" and false "equivalent" at
true differences of 0 and +-margin for k = 1, 3, 5, 8 draws (``pipeline.stats.power.draw_calibration``).

    .venv/bin/python scripts/null_sim.py [--reps 400] [--draws] [--margin 0.04] [--out null_sim.json]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from pipeline.stats.power import draw_calibration, null_simulation


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=400)
    ap.add_argument("--out", default="")
    ap.add_argument("--draws", action="store_true", help="the calibration with between-draw variance instead")
    ap.add_argument("--margin", type=float, default=0.04, help="the equivalence margin (--draws), fixed beforehand")
    args = ap.parse_args()
    rows = draws_table(args.reps, args.margin) if args.draws else null_table(args.reps)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rows, f, indent=1)


def draws_table(reps: int, margin: float) -> list[dict]:
    """false ahead / false equivalent per number of draws and true difference, printed as a markdown table."""
    rows = []
    sd = float(np.sqrt(0.05 * 0.95 / reps))
    print(f"simulation sd at 5%: {sd:.3f}\n| draws | true a - b | false ahead | false equivalent |\n|---|---|---|---|")
    for k in (1, 3, 5, 8):
        for diff in (0.0, margin, -margin):
            r = draw_calibration(k, diff, margin, reps=reps, seed=100 * k + int(1000 * diff))
            rows.append({"draws": k, "true_diff": diff, "margin": margin, "reps": reps, **r})
            eq = "-" if np.isnan(r["false_equivalent"]) else f"{r['false_equivalent']:.3f}"
            print(f"| {k} | {diff:+.3f} | {r['false_ahead']:.3f} | {eq} |", flush=True)
    return rows


def null_table(reps: int) -> list[dict]:
    """The null simulation's rates per number of seeds, old method against new, printed as a markdown table."""
    rows = []
    print("| seeds | old | new | simulation sd (at 5%) |\n|---|---|---|---|")
    for k in (1, 3, 5):
        old, new = null_simulation(k, "old", reps=reps), null_simulation(k, "new", reps=reps)
        sd = float(np.sqrt(0.05 * 0.95 / reps))
        rows.append({"seeds": k, "old": old, "new": new, "reps": reps})
        print(f"| {k} | {old:.3f} | {new:.3f} | {sd:.3f} |", flush=True)
    return rows


if __name__ == "__main__":
    main()
