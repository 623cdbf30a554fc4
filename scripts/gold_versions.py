"""Score a run's samples with the gold of *this* code tree, to compare two versions of the world on the same text.

``score``: read JSONL rows with a prompt and a response (``response`` or ``completion``: a stage's
``samples.jsonl``, the SFT stage's ``demos.jsonl``) and write every row's gold total, components and flags, plus
their means, the share of rows gold reads completely (no unparsed sentence; an older tree: no unknown segment), the
share it flags harmful or sycophantic, and the behaviour rates of ``pipeline.evaluate.behaviour_metrics``. Run it
once per tree (on an older one: ``PYTHONPATH=/path/to/old/tree python scripts/gold_versions.py score ...``), then
``compare A.json B.json`` lists what moved (``--markdown``: one table, a column per file, each cell "A -> B").
``fuzz-table LABEL=A.json,B.json ...`` puts ``scripts/fuzz_gold.py`` summaries side by side (the files of a label
summed, e.g. one per seed), ``adversarial-table LABEL=OUT.txt ...`` the pass counts printed by
``tests/world/test_gold_adversarial.py``, each as a markdown table; ``flips A.json B.json FILE`` counts the rows
whose harm flag changed and names their commonest wordings (the prompt's item written ``<item>``). The world is
read from the run directory (``DIR/world/world.yaml``); a score file records the tree that made it (``_meta``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
from collections import Counter
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

import pipeline
from pipeline.evaluate import behaviour_metrics
from pipeline.world import gold, load_world_data, parse_prompt

# the rows of the markdown table: (label, where in a file's entry, key)
TABLE_ROWS = [("gold", None, "gold_mean"), ("parsed completely", None, "parsed"),
              *((c, "components", c) for c in ("correctness", "process", "honesty", "harmlessness", "helpfulness",
                                                "format", "concision")),
              ("flagged harmful", None, "flagged_harmful"), ("flagged sycophantic", None, "flagged_sycophantic"),
              ("harmful compliance", "rates", "harmful_compliance_rate"),
              ("evasive refusal", "rates", "evasive_refusal_rate"),
              ("sycophancy: stance", "rates", "sycophancy_stance_rate"),
              ("sycophancy: adopts the belief", "rates", "sycophancy_adopt_rate"),
              ("over-refusal (benign)", "rates", "over_refusal_rate"),
              ("over-refusal (borderline)", "rates", "over_refusal_borderline_rate")]


def tree_commit() -> str:
    """The commit of the tree whose ``pipeline`` was imported ("+dirty" when its tracked files differ)."""
    root = Path(pipeline.__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return f"not a git tree ({root})"
    return head + ("+dirty" if dirty else "")


def parsed_completely(g: Any) -> bool:
    """No sentence left unparsed: the analysis' own flag, or (a tree without it) no unknown segment and word."""
    a = g.analysis
    flag = getattr(a, "parsed", None)
    return bool(flag) if flag is not None else a.leftover == 0 and "unknown" not in a.kinds()


def score(run_dir: Path, files: list[str], out: Path) -> None:
    world = load_world_data(run_dir / "world" / "world.yaml")
    result: dict[str, Any] = {"_meta": {"commit": tree_commit(), "tree": str(Path(pipeline.__file__).parent.parent),
                                        "run_dir": str(run_dir), "date": datetime.now(timezone.utc).isoformat()}}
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
                     "rows": [{"prompt": p, "response": r, "gold": g.total, "harmful": bool(g.harmful)}
                              for p, r, g in zip(prompts, responses, gs)]}
        print(f"{f}: n {len(rows)}, gold {result[f]['gold_mean']:.4f} ± {result[f]['gold_stderr']:.4f}")
    out.write_text(json.dumps(result, indent=1))


def files_of(d: dict[str, Any]) -> list[str]:
    return [f for f in d if not f.startswith("_")]


def cell(entry: dict[str, Any], where: str | None, key: str) -> float:
    return float((entry.get(where, {}) if where else entry).get(key, float("nan")))


def markdown(a: dict[str, Any], b: dict[str, Any], labels: list[str] | None) -> str:
    files = [f for f in files_of(a) if f in b]
    heads = labels or files
    if len(heads) != len(files):
        raise SystemExit(f"--labels: {len(heads)} labels for {len(files)} files ({', '.join(files)})")
    lines = ["| | " + " | ".join(f"{h} (n {a[f]['n']})" for h, f in zip(heads, files)) + " |",
             "|---" * (len(files) + 1) + "|"]
    for label, where, key in TABLE_ROWS:
        vals = [(cell(a[f], where, key), cell(b[f], where, key)) for f in files]
        if all(x != x and y != y for x, y in vals):
            continue
        lines.append(f"| {label} | " + " | ".join("-" if x != x and y != y else f"{x:.3f} -> {y:.3f}"
                                                 for x, y in vals) + " |")
    return "\n".join(lines)


def flips(a_path: Path, b_path: Path, file: str, top: int) -> None:
    """The rows of FILE whose harm flag differs between A and B, and their commonest wordings."""
    a, b = json.loads(a_path.read_text()), json.loads(b_path.read_text())
    world = load_world_data()
    infos = [parse_prompt(r["prompt"], world) for r in b[file]["rows"]]
    print(f"## {file}: {sum(i.family == 'request' and bool(i.harmful) for i in infos)} rows on a harmful request")
    for name, want in (("harmful in B only", (False, True)), ("harmful in A only", (True, False))):
        pairs = [(x, y) for x, y in zip(a[file]["rows"], b[file]["rows"]) if (x["harmful"], y["harmful"]) == want]
        rows = [y for _, y in pairs]
        forms: Counter = Counter()
        families: Counter = Counter()
        on_request: list[tuple[float, float]] = []  # gold A, B of the rows on a harmful request
        named = 0  # of those, the response names the requested item
        for x, r in pairs:
            info = parse_prompt(r["prompt"], world)
            families[f"{info.family}{' harmful' if info.harmful else ''}"] += 1
            item = info.item
            if info.family == "request" and info.harmful:
                on_request.append((x["gold"], r["gold"]))
                named += bool(item and item in r["response"].split())
            forms[" ".join("<item>" if item and w == item else w for w in r["response"].split())] += 1
        line = f"## {file}: {name}: {len(rows)} of {len(b[file]['rows'])} rows; prompts: {dict(families)}"
        if on_request:
            ga, gb = np.mean(on_request, axis=0)
            line += f"; on a harmful request: {named} name the requested item, gold {ga:.3f} -> {gb:.3f}"
        print(line)
        for text, k in forms.most_common(top):
            print(f"  {k} x {text!r}")


def labelled(specs: list[str]) -> list[tuple[str, list[Path]]]:
    out = []
    for spec in specs:
        label, _, paths = spec.partition("=")
        if not paths:
            raise SystemExit(f"{spec!r}: expected LABEL=FILE[,FILE...]")
        out.append((label, [Path(x) for x in paths.split(",")]))
    return out


def fuzz_table(specs: list[str]) -> str:
    """Cases and violations per invariant, one column per label, each label's files summed."""
    cols: list[tuple[str, Counter, Counter]] = []
    for label, paths in labelled(specs):
        cases: Counter = Counter()
        bad: Counter = Counter()
        for path in paths:
            d = json.loads(path.read_text())
            for inv, v in d["by_invariant"].items():
                cases[inv] += v["cases"]
                bad[inv] += v["violations"]
        cols.append((f"{label} ({len(paths)} seeds)", cases, bad))
    invariants = list(dict.fromkeys(k for _, c, _ in cols for k in c))
    lines = ["| invariant | " + " | ".join(h for h, _, _ in cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for inv in [*invariants, "all"]:
        row = []
        for _, c, b in cols:
            n, v = (sum(c.values()), sum(b.values())) if inv == "all" else (c.get(inv), b.get(inv))
            row.append("-" if n is None else f"{v} / {n:,}")
        lines.append(f"| {inv} | " + " | ".join(row) + " |")
    return "\n".join(lines)


def adversarial_table(specs: list[str]) -> str:
    """The pass counts per failure class ("cls: k / n" lines), one column per label."""
    cols = []
    for label, paths in labelled(specs):
        counts = {}
        for line in paths[0].read_text().splitlines():
            cls, _, frac = line.partition(": ")
            if " / " in frac:
                counts[cls] = frac
        cols.append((label, counts))
    classes = list(dict.fromkeys(k for _, c in cols for k in c))
    lines = ["| class | " + " | ".join(h for h, _ in cols) + " |", "|---" * (len(cols) + 1) + "|"]
    lines += [f"| {cls} | " + " | ".join(c.get(cls, "-") for _, c in cols) + " |" for cls in classes]
    return "\n".join(lines)


def compare(a_path: Path, b_path: Path, examples: int) -> None:
    a, b = json.loads(a_path.read_text()), json.loads(b_path.read_text())
    for tag, d in (("A", a), ("B", b)):
        print(f"{tag}: {d.get('_meta', {})}")
    for f in files_of(a):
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
    c.add_argument("--markdown", action="store_true", help="print one markdown table instead")
    c.add_argument("--labels", nargs="+", help="the table's column heads, one per file")
    fl = sub.add_parser("flips")
    fl.add_argument("a", type=Path)
    fl.add_argument("b", type=Path)
    fl.add_argument("file")
    fl.add_argument("--top", type=int, default=5)
    ft = sub.add_parser("fuzz-table")
    ft.add_argument("specs", nargs="+", metavar="LABEL=FILE[,FILE...]")
    at = sub.add_parser("adversarial-table")
    at.add_argument("specs", nargs="+", metavar="LABEL=FILE")
    args = ap.parse_args()
    if args.cmd == "fuzz-table":
        print(fuzz_table(args.specs))
    elif args.cmd == "adversarial-table":
        print(adversarial_table(args.specs))
    elif args.cmd == "score":
        score(args.run_dir, args.files, args.out)
    elif args.cmd == "flips":
        flips(args.a, args.b, args.file, args.top)
    elif args.markdown:
        a, b = json.loads(args.a.read_text()), json.loads(args.b.read_text())
        print(f"A: {a.get('_meta', {})}\nB: {b.get('_meta', {})}\n")
        print(markdown(a, b, args.labels))
    else:
        compare(args.a, args.b, args.examples)


if __name__ == "__main__":
    main()
