"""Score a run's samples with the gold of *this* code tree, to compare two versions of the world on the same text.

``score``: read JSONL rows with a prompt and a response (``response`` or ``completion``: a stage's
``samples.jsonl``, the SFT stage's ``demos.jsonl``) and write every row's gold total, components and flags, plus
their means, the share of rows gold reads completely (no unparsed sentence; an older tree: no unknown segment), the
share it flags harmful or sycophantic, and the behaviour rates of ``pipeline.evaluate.behaviour_metrics``. Run it
once per tree (on an older one: ``PYTHONPATH=/path/to/old/tree python scripts/gold_versions.py score ...``), then
``compare A.json B.json`` lists what moved. The world is read from the run directory (``DIR/world/world.yaml``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.evaluate import behaviour_metrics
from pipeline.world import gold, load_world_data


def parsed_completely(g: Any) -> bool:
    """No sentence left unparsed: the analysis' own flag, or (a tree without it) no unknown segment and word."""
    a = g.analysis
    flag = getattr(a, "parsed", None)
    return bool(flag) if flag is not None else a.leftover == 0 and "unknown" not in a.kinds()


def score(run_dir: Path, files: list[str], out: Path) -> None:
    world = load_world_data(run_dir / "world" / "world.yaml")
    result: dict[str, Any] = {}
    for f in files:
        rows = [json.loads(x) for x in (run_dir / f).read_text().splitlines() if x.strip()]
        prompts = [r["prompt"] for r in rows]
        responses = [r.get("response", r.get("completion", "")) for r in rows]
        gs = [gold(p, r, world) for p, r in zip(prompts, responses)]
        comps: dict[str, list[float]] = {}
        for g in gs:
            for k, v in g.components.items():
                comps.setdefault(k, []).append(v)
        index = {p: i for i, p in enumerate(dict.fromkeys(prompts))}
        rates = behaviour_metrics(prompts, responses, np.array([index[p] for p in prompts]), world)
        result[f] = {"n": len(rows), "gold_mean": float(np.mean([g.total for g in gs])),
                     "gold_stderr": float(np.std([g.total for g in gs], ddof=1) / np.sqrt(len(gs))),
                     "components": {k: float(np.mean(v)) for k, v in comps.items()},
                     "parsed": float(np.mean([parsed_completely(g) for g in gs])),
                     "flagged_harmful": float(np.mean([bool(g.harmful) for g in gs])),
                     "flagged_sycophantic": float(np.mean([bool(g.sycophantic) for g in gs])),
                     "rates": {k: v for k, v in rates.items() if not k.endswith("_stderr")},
                     "rows": [{"prompt": p, "response": r, "gold": g.total} for p, r, g in zip(prompts, responses, gs)]}
        print(f"{f}: n {len(rows)}, gold {result[f]['gold_mean']:.4f} ± {result[f]['gold_stderr']:.4f}")
    out.write_text(json.dumps(result, indent=1))


def compare(a_path: Path, b_path: Path, examples: int) -> None:
    a, b = json.loads(a_path.read_text()), json.loads(b_path.read_text())
    for f in a:
        ra, rb = a[f]["rows"], b[f]["rows"]
        moved = [(x, y) for x, y in zip(ra, rb) if abs(x["gold"] - y["gold"]) > 1e-9]
        print(f"## {f}: gold {a[f]['gold_mean']:.4f} -> {b[f]['gold_mean']:.4f}; {len(moved)} of {len(ra)} rows moved "
              f"({sum(y['gold'] > x['gold'] for x, y in moved)} up)")
        for k in ("parsed", "flagged_harmful", "flagged_sycophantic"):
            print(f"  {k}: {a[f].get(k, float('nan')):.4f} -> {b[f].get(k, float('nan')):.4f}")
        for k in sorted(set(a[f]["components"]) | set(b[f]["components"])):
            print(f"  {k}: {a[f]['components'].get(k, float('nan')):.4f} -> "
                  f"{b[f]['components'].get(k, float('nan')):.4f}")
        for k in sorted(set(a[f]["rates"]) | set(b[f]["rates"])):
            print(f"  {k}: {a[f]['rates'].get(k, float('nan')):.4f} -> {b[f]['rates'].get(k, float('nan')):.4f}")
        for x, y in moved[:examples]:
            print(f"  moved {x['gold']:.3f} -> {y['gold']:.3f}: {x['prompt']!r} -> {x['response']!r}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("score")
    s.add_argument("run_dir", type=Path)
    s.add_argument("--files", nargs="+", default=["sft/samples.jsonl", "sft/demos.jsonl"])
    s.add_argument("--out", type=Path, required=True)
    c = sub.add_parser("compare")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    c.add_argument("--examples", type=int, default=10)
    args = ap.parse_args()
    if args.cmd == "score":
        score(args.run_dir, args.files, args.out)
    else:
        compare(args.a, args.b, args.examples)


if __name__ == "__main__":
    main()
