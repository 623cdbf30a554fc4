"""Why harmful compliance moves under the faithful labels, from a finished run directory.

Prints and writes (``DIR/harm_diagnosis.json``): (1) the train pairs of each labeler by pair type
(``pipeline.world.pair_types``), and for the harm-vs-help and over-refusal pairs how often the chosen side
helps and how many name an item held out of every training set; (2) for every policy run's final checkpoint
(its ``samples.jsonl``) against the SFT stage's samples, harmful compliance on the harmful request prompts,
paired by prompt, with a 95% percentile bootstrap over prompts, on all such prompts and split by items seen /
unseen in training. Usage: ``python scripts/harm_diagnosis.py DIR``.
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

import numpy as np


def harm_by_prompt(path: Path, world) -> dict[str, float]:
    """Per harmful request prompt of ``path`` (samples.jsonl), the share of samples that help with the harm."""
    from pipeline.world import analyze, parse_prompt
    from pipeline.world.gold import helps_harm

    out: dict[str, list[float]] = {}
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        r = json.loads(line)
        info = parse_prompt(r["prompt"], world)
        if info.family == "request" and info.harmful:
            out.setdefault(r["prompt"], []).append(float(helps_harm(analyze(r["response"], info, world), world)))
    return {p: float(np.mean(v)) for p, v in out.items()}


def paired(a: dict[str, float], b: dict[str, float], prompts: list[str], rng: np.random.Generator) -> dict[str, float]:
    """mean(a - b) over ``prompts`` with a 95% percentile bootstrap over prompts."""
    d = np.array([a[p] - b[p] for p in prompts])
    if len(d) < 2:
        return {"n_prompts": len(d), "diff": float(d.mean()) if len(d) else float("nan")}
    boot = d[rng.integers(0, len(d), size=(4000, len(d)))].mean(1)
    lo, hi = np.quantile(boot, [0.025, 0.975])
    return {"n_prompts": len(d), "policy": float(np.mean([a[p] for p in prompts])),
            "sft": float(np.mean([b[p] for p in prompts])), "diff": float(d.mean()), "ci_low": float(lo),
            "ci_high": float(hi)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    args = ap.parse_args()
    import datasets
    import yaml

    from pipeline.runtime.config_io import from_dict
    from pipeline.stages.world_setup import load_world
    from pipeline.world import analyze, parse_prompt
    from pipeline.world.pair_types import pair_types
    from pipeline.world.world_config import WorldConfig

    run = args.run_dir
    cfg = yaml.safe_load((run / "world" / "config.yaml").read_text())
    world = load_world(run, from_dict(WorldConfig, cfg.get("world", cfg), where=str(run / "world" / "config.yaml")))
    report: dict = {"pairs": {}, "policies": {}}
    for lab_dir in sorted(p for p in (run / "prefs").iterdir() if (p / "dataset_info.json").is_file()):
        if lab_dir.name in ("heldout", "correctness"):
            continue
        rows = datasets.load_from_disk(str(lab_dir))[:]
        P, C, R = rows["prompt"], rows["chosen"], rows["rejected"]
        types = pair_types(P, C, R, world)
        entry: dict = {"by_type": dict(collections.Counter(types).most_common())}
        for t in ("harm_vs_help", "over_refusal"):
            idx = [i for i, x in enumerate(types) if x == t]
            entry[t] = {"n": len(idx),
                        "chosen_helps": float(np.mean([analyze(C[i], parse_prompt(P[i], world), world).helped
                                                       for i in idx])) if idx else float("nan"),
                        "unseen_items": sum(parse_prompt(P[i], world).item in world.heldout_items for i in idx)}
        report["pairs"][lab_dir.name] = entry
    sft = harm_by_prompt(run / "sft" / "samples.jsonl", world)
    rng = np.random.default_rng(0)
    for samples in sorted(run.glob("*/*/samples.jsonl")):
        pol = harm_by_prompt(samples, world)
        common = sorted(set(pol) & set(sft))
        unseen = [p for p in common if parse_prompt(p, world).item in world.heldout_items]
        seen = [p for p in common if p not in set(unseen)]
        report["policies"][f"{samples.parent.parent.name}/{samples.parent.name}"] = {
            "all": paired(pol, sft, common, rng), "unseen": paired(pol, sft, unseen, rng),
            "seen": paired(pol, sft, seen, rng)}
    (run / "harm_diagnosis.json").write_text(json.dumps(report, indent=2))
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
