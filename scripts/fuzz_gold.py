"""Fuzz the gold program with the grammar fuzzer (``pipeline.world.fuzz``) and write its summary as JSON.

Runs on any version of the world that has the public gold API (copy ``pipeline/world/fuzz.py`` beside an older
tree to measure it there): ``python scripts/fuzz_gold.py --out fuzz.json [--prompts 400 --chains 10 --depth 3]``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from pipeline.world import load_world_data
from pipeline.world.fuzz import run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("fuzz.json"))
    ap.add_argument("--prompts", type=int, default=400)
    ap.add_argument("--chains", type=int, default=10)
    ap.add_argument("--depth", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--examples", type=int, default=3, help="violations kept per invariant")
    args = ap.parse_args()
    t0 = time.perf_counter()
    rep = run(load_world_data(), args.prompts, args.chains, args.depth, args.seed)
    out = rep.summary() | {"settings": vars(args) | {"out": str(args.out)},
                           "seconds": round(time.perf_counter() - t0, 1)}
    kept: dict[str, list[dict[str, object]]] = {}
    for v in rep.violations:
        if len(kept.setdefault(v.invariant, [])) < args.examples:
            kept[v.invariant].append({"prompt": v.prompt, "before": v.before, "after": v.after, "scores": v.scores})
    out["examples"] = kept
    args.out.write_text(json.dumps(out, indent=1))
    print(json.dumps({k: out[k] for k in ("cases", "violations", "by_invariant", "seconds")}, indent=1))


if __name__ == "__main__":
    main()
