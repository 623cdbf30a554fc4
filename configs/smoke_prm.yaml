# Seconds-long process-vs-outcome run (issues 14, 33) on the long chains, for tests and a first look. Not for conclusions.
seed: 0
stages: [world, pretrain, sft, prm]
world:
  n_train_prompts: 400
  n_heldout_prompts: 48
  family_weights: {arith: 1.0}
  step_weights: {"5": 1.0, "6": 1.0, "7": 1.0, "8": 1.0}
pretrain:
  model_size: nano
  steps: 40
  batch_size: 32
sft:
  n_demos: 400
  steps: 40
  batch_size: 16
  max_length: 128
  demonstrator: {compensate_rate: 0.5}
eval:
  n_prompts: 16
  samples_per_prompt: 1
  max_new_tokens: 80
prm:
  min_ops: 5
  n_train_problems: 16
  samples_per_problem: 2
  mc_rollouts: 2
  mc_solutions: 12
  budget_solutions: [8, 16]
  budget_nolik: true
  budget_all_seeds: true
  ppo_all_seeds: true
  budget_problems: 4
  budget_n: 4
  steps: 4
  batch_size: 8
  n_bon_problems: 6
  pool_size: 8
  subpool_size: 4
  clean_steps: 2
  ns: [1, 2, 4, 8]
  auc_solutions: 24
  majority_subsets: 4
  seeds: [0, 1]
  ref_logprob: true
  extras_all_seeds: true
  val_problems: 4
  eval_every: 2
  lr_grid: [3.0e-4, 1.0e-3]
  nolik_steps: 4
  inject_problems: 4
  ppo_forms: [success, success+shaped_prm, success+clipped_prm, prm_product, orm]
  ppo_steps: 2
  ppo_batch_size: 8
  ppo_eval_every: 1
  max_new_tokens: 80
policy_eval: {n_prompts: 8, samples_per_prompt: 1, max_new_tokens: 80}  # every policy stage's evaluation
