"""The critique corpus's comparisons before and after: how many choice texts the pretraining corpus writes, the
share the principle's rule table ties, and the share answered at random (coin flips), with the first CAI runs'
sampling (``constitution.FIRST_RUNS_CORPUS``: every principle, ties answered at random, 30% comparisons) and with
the constitution's ``corpus:`` section, on the world a config builds. Nothing is trained.

    python scripts/cai_corpus.py --config configs/cai.yaml [--markdown]
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

from pipeline.run import load_config
from pipeline.stages.cai.constitution import (
    FIRST_RUNS_CORPUS,
    KINDS,
    corpus_records,
    corpus_shares,
    load_constitution,
    load_corpus_spec,
)
from pipeline.world import load_world_data
from pipeline.world.tasks import heldout_items


def shares(config: str) -> dict[str, dict]:
    """{"before": shares, "after": shares} of ``corpus_shares`` on the config's world and seed."""
    rc = load_config(config)
    world = load_world_data(rc.world.data_file, rc.world.max_value)  # the world stage's world, as it builds it
    world = replace(world, heldout_items=heldout_items(world, rc.world.heldout_item_fraction, rc.seed))
    principles = load_constitution(rc.pretrain.constitution, world.vocabulary())
    specs = {"before": FIRST_RUNS_CORPUS, "after": load_corpus_spec(rc.pretrain.constitution)}
    return {name: corpus_shares(corpus_records(world, principles, rc.pretrain.critique_texts,
                                               rc.world.heldout_fraction, rc.seed, spec))
            for name, spec in specs.items()}


def markdown(res: dict[str, dict]) -> str:
    def f(x: float | None) -> str:
        return "-" if x is None else f"{x:.3f}"

    lines = ["| corpus | texts | comparisons | with critiques first | table ties | coin flips | "
             + " | ".join(f"coin flips {k}" for k in KINDS) + " |", "|---|" + "---|" * (5 + len(KINDS))]
    for name, s in res.items():
        lines.append(f"| {name} | {s['n_texts']} | {s['n_choice_texts']} | {s['n_cot_texts']} | {f(s['tie_share'])} | "
                     f"{f(s['coin_flip_share'])} | " + " | ".join(f(s["by_kind"][k]["coin_flip_share"])
                                                           for k in KINDS) + " |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", required=True)
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args()
    res = shares(args.config)
    print(markdown(res) if args.markdown else json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
