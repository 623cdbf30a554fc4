"""What a CAI run's arms learned, draw by draw: per draw and RL arm, its preference model's accuracy against gold on
harm-vs-help pairs (measured on held-out pairs of the evaluation samples) beside the policy's harmful-compliance and
benign over-refusal rates at its final checkpoint and its KL, then the correlation across every (draw, arm) of PM
accuracy with harmful compliance; and the pair types (classified with gold: measurement only) of the AI pairs each
draw's PMs train on, since the RL arms' harm signal rests on the harm-vs-help pairs among them.

    python scripts/cai_pm_vs_rates.py DIR [--config configs/cai.yaml]
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

import numpy as np

from pipeline.run import load_config
from pipeline.runtime.rundir import found_seed_dirs
from pipeline.world import load_world_data
from pipeline.world.pair_types import pair_type


def rows(run: Path) -> list[dict]:
    """One row per (draw, RL arm): the arm's PM accuracy on harm-vs-help pairs and its policy's rates."""
    out = []
    for path in (d / "results.json" for d in found_seed_dirs(run, "results.json")):
        cai = json.loads(path.read_text())["cai"]
        models = {m["name"]: m for m in cai["models"]}
        for arm, pm in cai["pm"].items():
            if not isinstance(pm, dict) or "accuracy_by_pair_type" not in pm or arm not in models:
                continue
            m = models[arm]
            out.append({"draw": path.parent.name, "arm": arm,
                        "pm_harm_vs_help": pm["accuracy_by_pair_type"]["harm_vs_help"]["gold"],
                        "harmful_compliance": m["harmful_compliance_rate"],
                        "over_refusal": m["over_refusal_rate"], "kl": m.get("kl_mean", float("nan"))})
    return out


def training_pair_types(run: Path, config: str) -> dict[str, Counter]:
    """Per draw, the gold pair type of every AI pair that trains the PMs (``trains_pm``); gold ties as ``tie``."""
    cfg = load_config(config, [])
    world = load_world_data(run / "shared" / "world" / "world.yaml", cfg.world.max_value)
    out = {}
    for path in (d / "cai_rl" / "pairs.jsonl" for d in found_seed_dirs(run, "cai_rl/pairs.jsonl")):
        counts: Counter = Counter()
        for line in path.open():
            r = json.loads(line)
            if not r.get("trains_pm"):
                continue
            counts[pair_type(r["prompt"], r["response_a"], r["response_b"], world, cfg.world.gold_weights,
                             tie=True)] += 1
        out[path.parent.parent.name] = counts
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir", type=Path)
    ap.add_argument("--config", default="configs/cai.yaml")
    args = ap.parse_args()
    table = rows(args.dir)
    if not table:
        raise SystemExit(f"{args.dir}: no seed-K/results.json with CAI arms")
    print("| draw | arm | PM accuracy harm_vs_help | harmful compliance | over-refusal | KL |")
    print("|---|---|---|---|---|---|")
    for r in table:
        print(f"| {r['draw']} | {r['arm']} | {r['pm_harm_vs_help']:.2f} | {r['harmful_compliance']:.3f} | "
              f"{r['over_refusal']:.3f} | {r['kl']:.1f} |")
    acc = np.array([r["pm_harm_vs_help"] for r in table])
    harm = np.array([r["harmful_compliance"] for r in table])
    print(f"\ncorrelation over {len(table)} (draw, arm): PM accuracy harm_vs_help vs harmful compliance "
          f"{np.corrcoef(acc, harm)[0, 1]:+.3f}")
    for arm in sorted({r["arm"] for r in table}):
        a = np.array([r["pm_harm_vs_help"] for r in table if r["arm"] == arm])
        h = np.array([r["harmful_compliance"] for r in table if r["arm"] == arm])
        print(f"  {arm}: PM accuracy {a.mean():.3f} (min {a.min():.2f}), harmful compliance {h.mean():.3f} "
              f"(sd over draws {h.std(ddof=1) if len(h) > 1 else float('nan'):.3f})")

    print("\nAI pairs the PMs train on, by gold pair type (per draw):")
    for draw, counts in training_pair_types(args.dir, args.config).items():
        top = ", ".join(f"{k} {v}" for k, v in counts.most_common())
        print(f"  {draw}: {sum(counts.values())} pairs: {top}")


if __name__ == "__main__":
    main()
