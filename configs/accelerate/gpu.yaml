# N GPUs on one machine (set num_processes to the GPU count): `accelerate launch --config_file
# configs/accelerate/gpu.yaml -m pipeline run --config FILE --out DIR`. Each process trains on its own GPU over NCCL;
# rank 0 writes the run directory and evaluates. mixed_precision: 'no' would reach the TRL stages (sft, dpo, grpo,
# rloo) and PPO's accelerator through ACCELERATE_MIXED_PRECISION (rm and online_dpo train in float32 either way);
# not tested on GPUs here (the development machines have none), so float32 ('no') is the default.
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
