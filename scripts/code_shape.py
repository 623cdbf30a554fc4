"""The shape of the package, for the house rules and docs/results.md: modules at the root of ``pipeline/``, the
packages, the longest functions and modules, and lines over the linter's limit.

    python scripts/code_shape.py [--root DIR] [--top 10] [--json OUT]

Reads source with ``ast`` only (nothing is imported), so it runs on any checkout, old or new: run it on two commits
(``git worktree add``) to compare them.
"""

from __future__ import annotations

import argparse
import ast
import json
from pathlib import Path


def shape(root: Path, top: int = 10, line_limit: int = 120) -> dict[str, object]:
    """Counts and top-``top`` lists for the ``pipeline/`` package under ``root``."""
    pkg = root / "pipeline"
    files = sorted(pkg.rglob("*.py"))
    functions, modules, long_lines = [], [], 0
    for path in files:
        text = path.read_text()
        rel = str(path.relative_to(root))
        modules.append((len(text.splitlines()), rel))
        long_lines += sum(len(line) > line_limit for line in text.splitlines())
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                functions.append((node.end_lineno - node.lineno + 1, f"{rel}:{node.name}"))
    functions.sort(reverse=True)
    modules.sort(reverse=True)
    return {"root_modules": sorted(p.name for p in pkg.glob("*.py")),
            "packages": sorted(str(p.parent.relative_to(root)) for p in pkg.rglob("__init__.py")),
            "n_modules": len(files), "n_lines": sum(n for n, _ in modules),
            "longest_functions": functions[:top], "functions_over_80": sum(n > 80 for n, _ in functions),
            "largest_modules": modules[:top], f"lines_over_{line_limit}": long_lines}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, default=Path(__file__).resolve().parents[1])
    ap.add_argument("--top", type=int, default=10)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    s = shape(args.root, args.top)
    print(f"{len(s['root_modules'])} modules at the root of pipeline/, {s['n_modules']} in all "
          f"({s['n_lines']} lines); {s['functions_over_80']} functions over 80 lines; "
          f"{s['lines_over_120']} lines over 120 characters")
    print("| lines | function |\n|---|---|")
    for n, name in s["longest_functions"]:
        print(f"| {n} | `{name}` |")
    if args.json:
        args.json.write_text(json.dumps(s, indent=1))


if __name__ == "__main__":
    main()
