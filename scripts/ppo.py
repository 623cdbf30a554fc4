"""Run the `ppo` stage: `python scripts/ppo.py --config FILE --out DIR` (same as `rlhf ppo`), also under a distributed
launch, as every trainer stage: rank 0 runs the stage as `rlhf ppo` does (stage directory, DONE, summary), the other
ranks join its training loop (gradients averaged by DDP, rollouts split between processes; ``pipeline.run.run_stage``).

Two CPU processes: `accelerate launch --multi_gpu --num_processes 2 scripts/ppo.py ...` (accelerate's torchrun
path; without GPUs it is MULTI_CPU over gloo), `accelerate launch --config_file configs/accelerate/cpu_2proc.yaml
scripts/ppo.py ...` or `torchrun --nproc_per_node 2 scripts/ppo.py ...`. accelerate's `--cpu --num_processes 2` (and
`--num_processes 2` alone on a machine without GPUs) starts several processes only through mpirun; without it, it
starts one, and the command says so on stderr."""

import sys

from pipeline.cli import main

if __name__ == "__main__":
    sys.exit(main(["ppo", *sys.argv[1:]]))
