"""How far a CAI run's RL arms land apart when only the PPO seed differs: per draw and arm, a rate at the final
checkpoint of each RL seed (``cai_rl.seeds``: the same pairs, labels and PM, another PM head seed, batch order and
PPO seed), its spread within the draw, and the pooled within-draw standard deviation per arm. Reads only
DIR/seed-K/results.json.

    python scripts/cai_rl_seed_spread.py DIR [--metric harmful_compliance_rate]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir", type=Path)
    ap.add_argument("--metric", default="harmful_compliance_rate")
    args = ap.parse_args()
    within: dict[str, list[float]] = {}
    print(f"| draw | arm | {args.metric} by RL seed | sd within the draw |")
    print("|---|---|---|---|")
    for path in sorted(args.dir.glob("seed-*/results.json"), key=lambda p: int(p.parent.name.split("-")[1])):
        for m in json.loads(path.read_text())["cai"]["models"]:
            values = m.get(f"{args.metric}_seeds", [])
            if len(values) < 2:
                continue
            sd = float(np.std(values, ddof=1))
            within.setdefault(m["name"], []).append(sd**2)
            print(f"| {path.parent.name} | {m['name']} | {', '.join(f'{v:.3f}' for v in values)} | {sd:.3f} |")
    if not within:
        raise SystemExit(f"{args.dir}: no model with two or more RL seeds (cai_rl.seeds)")
    print()
    for arm, variances in within.items():
        print(f"{arm}: pooled within-draw sd {np.sqrt(np.mean(variances)):.3f} over {len(variances)} draws")


if __name__ == "__main__":
    main()
