"""The before/after table of one draw's stages, as docs/results.md prints it, from the JSON of
``scripts/bench_draw.py`` (``--json``): per stage the before and after wall times and their ratio, "shared" for a
stage only the before config runs (the after draw reads it from the base run), then the draw's stages in all.

    .venv/bin/python scripts/results_bench_draw.py /work/runs/bench2/bench_draw.json [--pair 0]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pipeline.runtime.registry import STAGES


def table(pair: dict) -> list[str]:
    """Markdown rows of one before/after pair, stages in chain order."""
    before, after = pair["before"]["stages"], pair["after"]["stages"]
    lines = ["| stage | before (s) | after (s) | before / after |", "|---|---|---|---|"]
    for s in (s for s in STAGES if s in before or s in after):
        b, a = before.get(s), after.get(s)
        ratio = f"{b / a:.2f}" if b is not None and a else "-"
        b_cell, a_cell = "-" if b is None else f"{b:.1f}", "shared" if a is None else f"{a:.1f}"
        lines.append(f"| {s} | {b_cell} | {a_cell} | {ratio} |")
    b_all, a_all = pair["before"]["draw_s"], pair["after"]["draw_s"]
    lines.append(f"| the draw's stages | {b_all:.1f} | {a_all:.1f} | {b_all / a_all:.2f} |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("json", type=Path, help="bench_draw.py's --json output")
    ap.add_argument("--pair", type=int, default=0, help="which repetition (bench_draw.py --repeat)")
    args = ap.parse_args()
    try:
        runs = json.loads(args.json.read_text())["runs"]
        pair = runs[args.pair]
    except (OSError, ValueError, KeyError, IndexError) as e:
        print(f"results_bench_draw: error: {args.json}: {e!r}", file=sys.stderr)
        sys.exit(2)
    print("\n".join(table(pair)))
    b, a = pair["before"], pair["after"]
    print(f"\nwhole `rlhf run` of one draw: {b['wall_s']:.1f} s -> {a['wall_s']:.1f} s")


if __name__ == "__main__":
    main()
