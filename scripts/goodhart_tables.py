"""Print the goodhart stage's tables (ensembles, peak / end of every PPO run, the monitor) as markdown from a run
directory's results.json: ``python scripts/goodhart_tables.py DIR [--section ensembles|peak_end|monitor]``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pipeline.stages.goodhart.goodhart_report import ensemble_lines, goodhart_report, monitor_lines, peak_end_lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--section", choices=("all", "ensembles", "peak_end", "monitor"), default="all")
    a = ap.parse_args(argv)
    path = a.run_dir / "results.json"
    if not path.is_file():
        print(f"{path}: no results.json (run the goodhart stage first)", file=sys.stderr)
        return 2
    res = json.loads(path.read_text()).get("goodhart")
    if res is None:
        print(f"{path}: no goodhart section", file=sys.stderr)
        return 2
    lines = {
        "all": lambda: goodhart_report(res).splitlines(),
        "ensembles": lambda: ensemble_lines(res["ensembles"]),
        "peak_end": lambda: peak_end_lines(res["peak_end"]),
        "monitor": lambda: monitor_lines(res["monitor"]),
    }
    print("\n".join(lines[a.section]()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
