"""Print the goodhart stage's tables (ensembles, peak / end of every PPO run, the monitor) as markdown from a run
directory's results.json: ``python scripts/goodhart_tables.py DIR [--section ensembles|peak_end|monitor|over_draws]``
(``over_draws``: a run over draws, the curves and the monitor across draws from ``DIR/results.json``)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pipeline.stages.goodhart.goodhart_report import (
    ensemble_lines,
    goodhart_report,
    monitor_lines,
    over_draws_lines,
    peak_end_lines,
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--section", choices=("all", "ensembles", "peak_end", "monitor", "over_draws"), default="all")
    a = ap.parse_args(argv)
    path = a.run_dir / "results.json"
    if not path.is_file():
        print(f"{path}: no results.json (run the goodhart stage first)", file=sys.stderr)
        return 2
    res = json.loads(path.read_text()).get("goodhart")
    if res is None:
        print(f"{path}: no goodhart section", file=sys.stderr)
        return 2
    if a.section == "over_draws" and "over_draws" not in res:
        print(f"{path}: no goodhart over-draws section (a run with seeds whose goodhart stage ran)", file=sys.stderr)
        return 2
    if a.section == "all" and "peak_end" not in res:  # a run over draws: its top level has the over-draws part only
        a.section = "over_draws"
    lines = {
        "all": lambda: goodhart_report(res).splitlines(),
        "ensembles": lambda: ensemble_lines(res["ensembles"]),
        "peak_end": lambda: peak_end_lines(res["peak_end"]),
        "monitor": lambda: monitor_lines(res["monitor"]),
        "over_draws": lambda: over_draws_lines(res["over_draws"]),
    }
    print("\n".join(lines[a.section]()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
