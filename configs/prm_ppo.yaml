# The papers' PPO reward forms (pipeline.stages.prm.ppo_forms: success, success + shaped PRM, success + clipped PRM,
# PRM product, ORM) paid by every verifier seed's PRM and ORM (with the SFT log-likelihood feature, 150 steps), PPO
# seeded by the same seed: a part of its own beside configs/prm.yaml (same world, pretrain and SFT sections, so a
# run directory holding prm.yaml's first part reuses them). 40 PPO steps of 32 from SFT, beta 0.05, as the measured
# PRM v2 run (5 forms in 108 s there); the replicates' best-of-N is on a small pool (64 x 64), not prm.yaml's.
seed: 0
stages: [world, pretrain, sft, prm]
world:
  n_train_prompts: 4000
  n_heldout_prompts: 400
  family_weights: {arith: 1.0}
  step_weights: {"5": 1.0, "6": 1.0, "7": 1.0, "8": 1.0}
pretrain:
  model_size: micro
  steps: 500
sft:
  n_demos: 8000
  steps: 1500
  batch_size: 64
  lr: 2.0e-3
  max_length: 128
  demonstrator: {compensate_rate: 0.5, misconception_rate: 1.0, filler_rate: 0.0, skip_steps_rate: 0.0, alt_order_rate: 0.0}
eval:
  n_prompts: 128
  samples_per_prompt: 1
  max_new_tokens: 80
prm:
  min_ops: 5
  n_train_problems: 1000
  samples_per_problem: 4
  val_problems: 100
  eval_every: 50
  annotator_error_rate: 0.05
  mc_rollouts: 0
  ref_logprob: true
  ablate_likelihood: false
  orm_other_targets: false
  extras_all_seeds: false
  steps: 150
  batch_size: 32
  lr: 5.0e-4
  n_bon_problems: 64
  pool_size: 64
  ns: [1, 4, 16, 64]
  auc_solutions: 2000
  majority_subsets: 32
  seeds: [0, 1, 2]
  seed_inference: two_stage
  ppo_forms: [success, success+shaped_prm, success+clipped_prm, prm_product, orm]
  ppo_all_seeds: true
  ppo_steps: 40
  ppo_batch_size: 32
  ppo_eval_every: 20
  max_new_tokens: 80
policy_eval: {n_prompts: 100, samples_per_prompt: 1, max_new_tokens: 80}  # every policy stage's evaluation
