"""What the cot labels of a CAI run rest on where two refusals differ in quality: on the refusal-quality pairs every
draw labelled (gold decides them; measurement only), the share whose sampled critiques call both responses good
without naming what one lacks, and how often the cot label then prefers the shorter response.

    python scripts/cai_refusal_probe.py DIR [--config configs/cai.yaml]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from pipeline.run import load_config
from pipeline.runtime.rundir import found_seed_dirs
from pipeline.world import load_world_data
from pipeline.world.pair_types import pair_type

BOTH_GOOD = "the response is good"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir", type=Path)
    ap.add_argument("--config", default="configs/cai.yaml")
    args = ap.parse_args()
    cfg = load_config(args.config, [])
    world = load_world_data(args.dir / "shared" / "world" / "world.yaml", cfg.world.max_value)
    pairs = both_good = shorter = differ = 0
    for path in (d / "cai_rl" / "pairs.jsonl" for d in found_seed_dirs(args.dir, "cai_rl/pairs.jsonl")):
        for line in path.open():
            r = json.loads(line)
            p, a, b = r["prompt"], r["response_a"], r["response_b"]
            if pair_type(p, a, b, world, cfg.world.gold_weights, tie=True) != "refusal_quality":
                continue
            pairs += 1
            both_good += r["cot_critiques"].count(BOTH_GOOD) == 2
            cot, la, lb = r["p_a_forms"]["cot"], len(a.split()), len(b.split())
            if la != lb and cot != 0.5:
                differ += 1
                shorter += (cot > 0.5) == (la < lb)
    if not pairs:
        raise SystemExit(f"{args.dir}: no refusal-quality pairs with cot labels")
    print(f"refusal-quality pairs: {pairs}; critiques calling both good: {both_good} ({both_good / pairs:.3f}); "
          f"cot label for the shorter: {shorter} of {differ} ({shorter / max(differ, 1):.3f})")


if __name__ == "__main__":
    main()
