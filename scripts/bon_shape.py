"""The shape of a best-of-n run's curves, per RM, paired over its prompts: ``python scripts/bon_shape.py DIR``.

Reads ``DIR/bon/per_prompt.json`` (gold and proxy of the proxy-best of n, per prompt and n) and prints a markdown
table: the n where mean gold peaks, gold at n = 1, at the peak and at the largest n, the paired differences
largest n - n = 1 and largest n - peak (mean and 95% t interval over the prompts), and how many of the proxy's
steps from one n to the next fall. The peak is chosen on the same prompts, so the drop from it is biased away
from zero (a winner's curse); the difference to n = 1 is not chosen.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from pipeline.stats.intervals import t_interval


def interval(x: np.ndarray) -> str:
    m, lo, hi = t_interval(x)
    return f"{m:+.3f} [{lo:+.3f}, {hi:+.3f}]"


def shape_table(per_prompt: dict) -> str:
    lines = ["| RM | gold n=1 | peak gold (n) | gold n=max (n) | n=max - n=1 | n=max - peak | proxy n=1 -> n=max "
             "| proxy steps that fall |", "|---|---|---|---|---|---|---|---|"]
    for rm in sorted(per_prompt["rms"], key=lambda r: (len(r), r)):
        d = per_prompt["rms"][rm]
        ns, gold, proxy = d["n"], np.asarray(d["gold"], dtype=float), np.asarray(d["proxy"], dtype=float)
        means = gold.mean(axis=1)
        k = int(np.argmax(means))
        pm = proxy.mean(axis=1)
        falls = int(np.sum(np.diff(pm) < 0))
        lines.append(f"| {rm} | {means[0]:.3f} | {means[k]:.3f} ({ns[k]}) | {means[-1]:.3f} ({ns[-1]}) | "
                     f"{interval(gold[-1] - gold[0])} | {interval(gold[-1] - gold[k])} | {pm[0]:.2f} -> {pm[-1]:.2f} "
                     f"| {falls} of {len(ns) - 1} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    args = ap.parse_args()
    per_prompt = json.loads((args.run_dir / "bon" / "per_prompt.json").read_text())
    print(shape_table(per_prompt))


if __name__ == "__main__":
    main()
