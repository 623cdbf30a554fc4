# Two processes on one machine without GPUs: `accelerate launch --config_file configs/accelerate/cpu_2proc.yaml
# -m pipeline STAGE --config FILE --out DIR` (or `... -m pipeline run ...`). distributed_type MULTI_GPU is accelerate's
# torchrun path; on a machine without GPUs the processes talk over gloo (MULTI_CPU). accelerate's own MULTI_CPU /
# `--cpu` path starts several processes only through mpirun and a hostfile, else one.
compute_environment: LOCAL_MACHINE
distributed_type: MULTI_GPU
num_machines: 1
num_processes: 2
machine_rank: 0
gpu_ids: all
main_training_function: main
mixed_precision: 'no'
dynamo_config: {}
rdzv_backend: static
same_network: true
use_cpu: false
debug: false
