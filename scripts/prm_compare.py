"""Check a prm run against issue 43's contract and against another run of the same design, leaf by leaf.

    python scripts/prm_compare.py RUN [OTHER_RUN]

Prints the contract keys of ``RUN/results.json`` (``prm.step_auc`` by error kind for the likelihood and the PRM
without the feature, the likelihood's systematic AUC <= 0.7, the verdicts prm_min vs orm_min and vs majority,
``prm.seeds`` >= 3 entries) and, with OTHER_RUN, every numeric or text leaf of the two ``prm`` results that differs
(wall times, ``train_s`` and ``resumed`` left out: they describe the run, not the experiment), and how many agree.
Exit status 1 when the contract fails.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

RUN_FACTS = {"timings", "train_s", "resumed"}  # how the run went, not what it measured


def leaves(obj: Any, prefix: str = "") -> dict[str, Any]:
    """{dotted path: leaf} of nested dicts and lists, the keys in ``RUN_FACTS`` left out."""
    if isinstance(obj, dict):
        out: dict[str, Any] = {}
        for k, v in obj.items():
            if k not in RUN_FACTS:
                out |= leaves(v, f"{prefix}{k}.")
        return out
    if isinstance(obj, list):
        out = {}
        for i, v in enumerate(obj):
            out |= leaves(v, f"{prefix}{row_name(v, i)}.")
        return out
    return {prefix[:-1]: obj}


def row_name(row: Any, i: int) -> str:
    """A list entry's name: a best-of-N row by selector and N, a verdict by metric, N and pair, a label-budget or
    PPO row by its kind and seed (so a design that adds rows leaves the others' names as they were), else its
    index."""
    if not isinstance(row, dict):
        return str(i)
    if {"a", "b", "metric", "n"} <= set(row):
        return f"[{row['metric']}@{row['n']}:{row['a']}-{row['b']}]"
    fields = [f for f in ("name", "reward", "kind", "n", "n_solutions", "seed") if f in row]
    return "[" + ",".join(f"{f}={row[f]}" for f in fields) + "]" if fields else str(i)


def same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def contract(prm: dict[str, Any]) -> list[tuple[str, str, bool]]:
    """(check, measured value, holds) for each item of the contract."""
    auc = prm.get("step_auc", {})
    kinds = ("systematic", "slip", "injected")
    rows = []
    for v in ("likelihood", "prm_nolik"):
        got = {k: auc.get(v, {}).get(k) for k in kinds}
        shown = ", ".join(f"{k} {x:.3f}" if isinstance(x, float) else f"{k} {x}" for k, x in got.items())
        rows.append((f"step_auc.{v} by kind", shown, all(isinstance(x, float) for x in got.values())))
    sys_auc = auc.get("likelihood", {}).get("systematic")
    rows.append(("likelihood systematic AUC <= 0.7", f"{sys_auc}", isinstance(sys_auc, float) and sys_auc <= 0.7))
    for b in ("orm_min", "majority"):
        hits = [v for v in prm.get("verdicts", []) if v.get("a") == "prm_min" and v.get("b") == b]
        shown = "; ".join(f"{v.get('metric', '?')} N={v.get('n', '?')} {v['diff']:+.3f} {v['outcome']}" for v in hits)
        rows.append((f"verdict prm_min vs {b}", shown or "(none)", bool(hits)))
    seeds = prm.get("seeds", [])
    rows.append(("seeds >= 3", f"{seeds}", len(seeds) >= 3))
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("other", type=Path, nargs="?")
    args = ap.parse_args(argv)
    prm = json.loads((args.run / "results.json").read_text())["prm"]
    ok = True
    print(f"Contract ({args.run}/results.json, key prm):\n")
    print("| check | measured | holds |\n|---|---|---|")
    for check, shown, holds in contract(prm):
        print(f"| {check} | {shown} | {'yes' if holds else 'NO'} |")
        ok &= holds
    if args.other is not None:
        other = json.loads((args.other / "results.json").read_text())["prm"]
        a, b = leaves(prm), leaves(other)
        both = sorted(set(a) & set(b))
        differ = [k for k in both if not same(a[k], b[k])]
        print(
            f"\nAgainst {args.other}: {len(both)} leaves in both, {len(both) - len(differ)} equal, "
            f"{len(differ)} differ; {len(set(a) - set(b))} only in {args.run.name}, "
            f"{len(set(b) - set(a))} only in {args.other.name}"
        )
        for k in differ[:60]:
            print(f"- {k}: {a[k]} vs {b[k]}")
        if len(differ) > 60:
            print(f"- ... {len(differ) - 60} more")
        for name, only in ((args.run.name, set(a) - set(b)), (args.other.name, set(b) - set(a))):
            tops = sorted(
                {k.split(".")[0] + ("." + k.split(".")[1] if k.startswith(("bon", "verdicts")) else "") for k in only}
            )
            if tops:
                print(f"- only in {name}: {', '.join(tops[:30])}{' ...' if len(tops) > 30 else ''}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
