"""Run the `ppo` stage: `python scripts/ppo.py --config FILE --out DIR` (same as `rlhf ppo`), or with several
processes: rank 0 runs the stage as `rlhf ppo` does (stage directory, DONE, summary), the other ranks join its
training loop (gradients averaged by DDP, rollouts split between processes).

Two CPU processes: `accelerate launch --multi_gpu --num_processes 2 scripts/ppo.py ...` (accelerate's torchrun
path; without GPUs it is MULTI_CPU over gloo) or `torchrun --nproc_per_node 2 scripts/ppo.py ...`. accelerate's
`--cpu --num_processes 2` starts several processes only through mpirun (`--mpirun_hostfile`); without it, it
starts one, and this script says so on stderr."""

import argparse
import os
import sys
from pathlib import Path

from pipeline.cli import main


def worker(argv: list[str]) -> int:
    """A non-main rank: the same config, the stage's training loop, no run-directory bookkeeping."""
    from pipeline.run import load_config, quiet_libraries, stage_context
    from pipeline.rundir import is_done
    from pipeline.stages.ppo import loop as ppo

    p = argparse.ArgumentParser()
    p.add_argument("--config", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--force", action="store_true")
    p.add_argument("--set", action="append", default=[])
    args = p.parse_args(argv)
    cfg = load_config(args.config, args.set)
    quiet_libraries()
    out = Path(args.out)
    if is_done(out / "ppo") and not args.force:
        return 0
    ppo.run(cfg.ppo, stage_context(cfg, "ppo", out), out / "ppo")
    return 0


if __name__ == "__main__":
    env = os.environ
    if env.get("ACCELERATE_USE_CPU") == "True" and "MASTER_ADDR" in env and "WORLD_SIZE" not in env:
        print("scripts/ppo.py: accelerate --cpu without mpirun started ONE process; for several CPU processes use "
              "`accelerate launch --multi_gpu --num_processes N` or torchrun (see this script's docstring)",
              file=sys.stderr)
    rank = int(os.environ.get("RANK", "0"))
    sys.exit(main(["ppo", *sys.argv[1:]]) if rank == 0 else worker(sys.argv[1:]))
