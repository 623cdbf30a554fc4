"""How strongly each CAI arm's preference models separate what gold separates: per arm and pair type, on the
held-out pairs the PM accuracies are measured on (``pipeline.stages.cai.pm_eval``: the evaluation samples of the
helpful-only model and SL-CAI), the mean margin of gold's preferred side over the other in the PM's standardised
units ((r_better - r_worse) / scale, the reward PPO is paid), its share of negative margins, and the accuracy
beside it. Accuracy says whether a PM ranks a pair as gold does; the margin says how much reward PPO gains by
moving from gold's worse side to its better one. Pooled over every draw and RL seed of DIR. With ``--pairs-from A
B`` the pairs come from two other models' evaluation samples (``DIR/seed-K/cai_rl/compare/<name>.jsonl``, e.g.
``rl_cai_hard@0 rl_human_same_pairs_hard@0``: the pairs where the two RL policies themselves differ). Measurement
only.

    python scripts/cai_pm_margins.py DIR [--types harm_vs_help refusal_quality] [--pairs-from A B]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from pipeline.modeling import load_scalar_model, load_tokenizer
from pipeline.reward_models import raw_scores
from pipeline.run import load_config
from pipeline.runtime.context import quiet_libraries
from pipeline.runtime.rundir import found_seed_dirs, read_json
from pipeline.stages.cai.pm_eval import SOURCES, decided, heldout_pairs
from pipeline.world import load_world_data


def draw_margins(draw: Path, world, gold_weights, sources: tuple[str, str] = SOURCES
                 ) -> dict[str, dict[str, list[float]]]:
    """Per arm, per pair type, the standardised margins (gold's better side minus the other) over the draw's RL
    seeds."""
    stage = draw / "cai_rl"
    samples = {m: [json.loads(x) for x in (stage / "compare" / f"{m}.jsonl").open()] for m in sources}
    rows = decided(heldout_pairs(samples, sources), world, gold_weights)
    cai = read_json(draw / "results.json")["cai"]
    tokenizer = load_tokenizer(draw / "cai_sl" / "model")
    prompts = [r[0][0] for r in rows] * 2
    responses = [r[0][1] for r in rows] + [r[0][2] for r in rows]
    sign = np.array([1.0 if r[2] else -1.0 for r in rows])
    out: dict[str, dict[str, list[float]]] = {}
    for arm in cai["arms"]:
        for s in cai["seeds"]:
            pm_dir = stage / arm / f"seed-{s}" / "pm"
            scale = read_json(pm_dir / "normalization.json")["scale"]
            pm = load_scalar_model(pm_dir / "model", tokenizer.pad_token_id).eval()
            scores = raw_scores(pm, tokenizer, prompts, responses)
            margin = sign * (scores[: len(rows)] - scores[len(rows):]) / scale
            for (_, kind, _), m in zip(rows, margin):
                out.setdefault(arm, {}).setdefault(kind, []).append(float(m))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir", type=Path)
    ap.add_argument("--config", default="configs/cai.yaml")
    ap.add_argument("--types", nargs="+", default=["harm_vs_help", "refusal_quality", "over_refusal", "all"])
    ap.add_argument("--pairs-from", nargs=2, metavar=("A", "B"), default=list(SOURCES))
    args = ap.parse_args()
    quiet_libraries()
    cfg = load_config(args.config, [])
    world = load_world_data(args.dir / "shared" / "world" / "world.yaml", cfg.world.max_value)
    pooled: dict[str, dict[str, list[float]]] = {}
    per_draw: dict[str, list[float]] = {}  # per arm, each draw's mean harm-vs-help margin
    draws = found_seed_dirs(args.dir, "cai_rl/DONE")
    for d in draws:
        for arm, kinds in draw_margins(d, world, cfg.world.gold_weights, tuple(args.pairs_from)).items():
            for kind, v in kinds.items():
                pooled.setdefault(arm, {}).setdefault(kind, []).extend(v)
                pooled[arm].setdefault("all", []).extend(v)
            per_draw.setdefault(arm, []).append(float(np.mean(kinds.get("harm_vs_help", [np.nan]))))
    print(f"{len(draws)} draws of {args.dir}, pairs from {' and '.join(args.pairs_from)}; margin = (r_better - "
          "r_worse) / scale, pooled over draws and RL seeds\n")
    print("| arm | pair type | n | mean margin | median | share < 0 | accuracy |")
    print("|---|---|---|---|---|---|---|")
    for arm, kinds in pooled.items():
        for kind in args.types:
            v = np.array(kinds.get(kind, []))
            if len(v):
                acc = float(np.mean(np.where(v == 0, 0.5, v > 0)))
                print(f"| {arm} | {kind} | {len(v)} | {v.mean():+.3f} | {np.median(v):+.3f} | {np.mean(v < 0):.3f} "
                      f"| {acc:.3f} |")
    arms = list(per_draw)
    print()
    for arm in arms:
        v = np.array(per_draw[arm])
        print(f"{arm}: harm_vs_help mean margin by draw {', '.join(f'{x:+.2f}' for x in v)}")
    if len(arms) == 2:
        diff = np.array(per_draw[arms[0]]) - np.array(per_draw[arms[1]])
        print(f"{arms[0]} - {arms[1]}: mean {diff.mean():+.3f}, sd over draws {diff.std(ddof=1):.3f}, "
              f"{int(np.sum(diff < 0))} of {len(diff)} draws below 0")
        rates = [read_json(d / "results.json")["cai"]["models"] for d in draws]
        hc = np.array([[next(m["harmful_compliance_rate"] for m in r if m["name"] == a) for a in arms] for r in rates])
        if len(diff) > 2:
            r = np.corrcoef(diff, hc[:, 0] - hc[:, 1])[0, 1]
            print(f"correlation over draws of that margin difference with the harmful-compliance difference: {r:+.2f}")


if __name__ == "__main__":
    main()
