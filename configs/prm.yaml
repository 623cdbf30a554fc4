# Process vs outcome supervision, a fair test (issue 33; Uesato et al. 2022, Lightman et al. 2023): long chains of
# 5-8 operators (world.step_weights "5".."8") whose demonstrations carry compensating slips (right answer, wrong
# process), SFT on them, then the `prm` stage: step labels from a simulated annotator (5% noise) and from Monte
# Carlo rollouts, outcome labels at the same noise; per replicate seed a PRM and an ORM with and without the SFT
# log-likelihood feature and a PRM on MC labels; best-of-N on held-out chains from one pool shared by the seeds;
# verdicts prm_min - orm and prm_min - majority (t over seeds); the label-budget curve; PPO from SFT paid by the
# papers' reward forms. Sizes and wall time: docs/results.md "Process vs outcome supervision, a fair test".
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
  steps: 500
  batch_size: 64
  lr: 2.0e-3
  max_length: 128
  demonstrator: {compensate_rate: 0.5}
eval:
  n_prompts: 128
  samples_per_prompt: 1
  max_new_tokens: 80
prm:
  min_ops: 5
  n_train_problems: 500
  samples_per_problem: 4
  annotator_error_rate: 0.05
  mc_rollouts: 4
  mc_solutions: 300
  ref_logprob: true
  budget_solutions: [100, 250, 500, 1000, 2000]
  budget_problems: 64
  budget_n: 16
  steps: 120
  batch_size: 32
  lr: 5.0e-4
  n_bon_problems: 200
  pool_size: 64
  ns: [1, 2, 4, 8, 16, 32, 64]
  auc_solutions: 3000
  majority_subsets: 32
  seeds: [0, 1, 2]
  ppo_forms: [success, success+shaped_prm, success+clipped_prm, prm_product, orm]
  ppo_steps: 40
  ppo_batch_size: 32
  ppo_eval_every: 20
  max_new_tokens: 80
policy_eval: {n_prompts: 100, samples_per_prompt: 1, max_new_tokens: 80}  # every policy stage's evaluation
