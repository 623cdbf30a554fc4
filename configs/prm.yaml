# Process vs outcome supervision, a fair test (Uesato et al. 2022, Lightman et al. 2023): long chains of
# 5-8 operators (world.step_weights "5".."8") whose demonstrations carry compensating slips (right answer, wrong
# process); a math demonstrator (no fillers, no skipped steps, canonical order) and 1,500 SFT steps, so the
# generator solves a real share of the chains. Then the `prm` stage: step labels from a simulated annotator (5%
# noise) and from Monte Carlo rollouts, outcome labels at the same noise; per replicate seed a PRM and an ORM with
# the SFT log-likelihood feature (read on the whole pool of 1,024 samples per problem), the same without it and a
# PRM on MC labels (read on the first 64 samples); a noise-free PRM without the feature (capacity check, step AUC);
# best-of-N up to N = 256 on 200 held-out chains; verdicts prm_min - orm and prm_min - majority at N = 256 (t over
# seeds); the label-budget curve (100 to 4,000 solutions); PPO from SFT paid by the papers' reward forms.
# Wall time (about 40 min on 2 cores) by part: results.json prm.timings and docs/results.md.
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
  annotator_error_rate: 0.05
  mc_rollouts: 4
  mc_solutions: 2000
  ref_logprob: true
  extras_all_seeds: true
  clean_steps: 600
  budget_solutions: [100, 250, 500, 1000, 2000, 4000]
  budget_problems: 200
  budget_n: 16
  steps: 150
  batch_size: 32
  lr: 5.0e-4
  n_bon_problems: 200
  pool_size: 1024
  subpool_size: 64
  ns: [1, 2, 4, 8, 16, 32, 64, 128, 256]
  auc_solutions: 6000
  majority_subsets: 32
  seeds: [0, 1, 2]
  ppo_forms: [success, success+shaped_prm, success+clipped_prm, prm_product, orm]
  ppo_steps: 40
  ppo_batch_size: 32
  ppo_eval_every: 20
  max_new_tokens: 80
policy_eval: {n_prompts: 100, samples_per_prompt: 1, max_new_tokens: 80}  # every policy stage's evaluation
