"""Run the `prm` stage: `python scripts/prm.py --config FILE --out DIR [--force] [--set key=value ...]`
(world and sft must be finished; same as `rlhf run` with `prm` in `stages:`)."""

import argparse
import sys
from pathlib import Path

from pipeline.run import load_config, quiet_libraries, run_stage, write_summary
from pipeline.runtime.config_io import ConfigError

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--config", required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument("--force", action="store_true")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args()
    try:
        cfg = load_config(args.config, args.set)
        quiet_libraries()
        seconds = run_stage("prm", cfg, Path(args.out), force=args.force)
        write_summary(cfg, Path(args.out))
    except (ConfigError, FileNotFoundError, ValueError) as e:
        print(f"prm: error: {e}", file=sys.stderr)
        sys.exit(2)
    print("prm: " + ("already done (use --force to redo)" if seconds is None else f"done in {seconds:.1f} s"))
