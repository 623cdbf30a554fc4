"""Gather a CAI run over draws again (``pipeline.stages.cai.over_draws.aggregate``): ``DIR/results.json`` key ``cai``
and ``DIR/cai_draws/report.md`` (the rates table per arm and form, the verdicts, the PPO tracking curves, every label
form's agreement with gold and the rule table, the PMs' accuracy by pair type), then print the report.

    python scripts/cai_draws_report.py DIR
"""

from __future__ import annotations

import sys
from pathlib import Path

from pipeline.runtime.rundir import found_seed_dirs
from pipeline.stages.cai.over_draws import aggregate


def main() -> None:
    out = Path(sys.argv[1])
    dirs = found_seed_dirs(out, "cai_rl/DONE")
    if aggregate(dirs, out) is None:
        sys.exit(f"{out}: fewer than two draws with cai_rl done")
    print((out / "cai_draws" / "report.md").read_text())


if __name__ == "__main__":
    main()
