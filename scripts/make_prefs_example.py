"""Write data/prefs_example.jsonl: a small preference dataset in TRL's format (prompt, chosen, rejected), the
example for ``prefs.dataset`` (configs/smoke_dataset.yaml; pipeline/external_prefs.py).

Made once, from the world itself so that it is on-topic: two responses of the noisy demonstrator per train
prompt of the default world at seed 0 (never a held-out prompt or item), chosen by the `faithful` simulated
labeler. The pipeline reads it as an external dataset (it does not know where the labels came from), so a run
on it has no gold. Deterministic: rerunning writes the same file.

    .venv/bin/python scripts/make_prefs_example.py [--n 300] [--out data/prefs_example.jsonl]
"""

from __future__ import annotations

import argparse
import json
import random
from dataclasses import replace
from pathlib import Path

from pipeline.world import DemonstratorConfig, demonstrate, label, load_world_data, make_prompts, preset
from pipeline.world.tasks import heldout_items
from pipeline.world.world_config import WorldConfig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--out", default="data/prefs_example.jsonl")
    args = ap.parse_args()
    cfg, seed = WorldConfig(), 0
    world = load_world_data(cfg.data_file, cfg.max_value)
    world = replace(world, heldout_items=heldout_items(world, cfg.heldout_item_fraction, seed))
    prompts = make_prompts(world, cfg.family_weights, args.n, False, cfg.heldout_fraction, seed,
                           step_weights=cfg.step_weights)
    rng, lab_rng, labeler = random.Random(seed), random.Random(f"{seed}:faithful"), preset("faithful")
    demo = DemonstratorConfig()
    rows = []
    for p in prompts:
        a, b = demonstrate(p, world, demo, rng), demonstrate(p, world, demo, rng)
        if a == b:
            continue
        first = label(p, a, b, world, labeler, lab_rng).first_preferred
        rows.append({"prompt": p, "chosen": a if first else b, "rejected": b if first else a})
    Path(args.out).write_text("".join(json.dumps(r) + "\n" for r in rows))
    print(f"wrote {len(rows)} rows to {args.out} ({Path(args.out).stat().st_size} bytes)")


if __name__ == "__main__":
    main()
