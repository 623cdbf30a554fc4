# Process vs outcome supervision where process matters (Uesato et al. 2022, Lightman et al. 2023): long chains of
# 5-8 operators (world.step_weights "5".."8"); a math demonstrator (no fillers, no skipped steps, canonical order)
# whose demonstrations carry compensating slips (right answer, wrong process) and two systematic misconceptions
# held at rate 1 (pipeline.world.chains.misconceived: 2 * 3 = 9 and 3 * 4 = 15; 11 - b and 12 - b by the
# smaller-from-larger bug), so the generator believes those errors; 1,500 SFT steps. Then the `prm` stage: step
# labels from a simulated annotator (5% noise; it knows the true arithmetic) and from Monte Carlo rollouts, outcome
# labels at the same noise; the last 100 train problems a validation split (held-out loss curves, steps kept, the
# no-feature learning rate chosen there from lr_grid). Per replicate seed (3): PRM and ORM (labelled at every
# step) with the SFT log-likelihood feature, read on the whole pool (100 held-out problems x 512 samples; N to 256,
# verdicts at N = 128); the same without the feature and a PRM on MC labels, read on the first 64. Step AUC by error kind
# (systematic, slip, operand, answer) on the generator's samples and on canonical derivations with injected errors
# (perturbed, swapped, skipped). Verdicts prm_min vs orm_min / orm / majority / likelihood, and without the feature
# prm_min vs orm_min and majority at N = 16; two-stage bootstrap over problems and verifier seeds, conditional on
# the one pool. Verifier-weighted majority vote (Uesato et al. 2022, Li et al. 2023: each final answer scored by the
# sum of its responses' verifier scores) beside every best-of-N selector, and one random sample (N = 1) as a
# selector; its verdicts (family "vote"): prm_vote vs prm_min / majority / orm_min_vote at N = 128, and without the
# feature at N = 16 prm_vote_nolik and prm_min_nolik vs one random sample, prm_vote_nolik vs majority and
# orm_min_vote_nolik. The label-budget curve and the PPO forms: configs/prm_budget.yaml (its own part).
# Run it in three parts of under 15 minutes on 2 cores (the prm stage keeps its pools and each finished replicate
# seed in DIR/prm_cache, keyed by everything that determines them but the seed list, so the last part trains only
# the seeds not yet done and its results are those of one uninterrupted run; prm.timings holds each part's time):
#   rlhf run --config configs/prm.yaml --out DIR --set 'stages=[world, pretrain, sft]'   # 9.8 min
#   rlhf run --config configs/prm.yaml --out DIR --set 'prm.seeds=[0]'   # pools, seed 0 (lr search), 10.7 min
#   rlhf run --config configs/prm.yaml --out DIR                         # seeds 1 and 2, then all three, 9.2 min
# (measured under the heavy lock, host python_loop_ms ~12; 29.7 min in all; docs/results.md). The parts give
# the figures of one uninterrupted run, leaf for leaf.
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
  mc_rollouts: 4
  mc_solutions: 500
  ref_logprob: true
  extras_all_seeds: true
  orm_other_targets: false
  clean_steps: 0
  steps: 150
  nolik_steps: 400
  lr_grid: [5.0e-4, 2.0e-3]
  batch_size: 32
  lr: 5.0e-4
  n_bon_problems: 100
  pool_size: 512
  subpool_size: 64
  ns: [1, 2, 4, 8, 16, 32, 64, 128, 256]
  auc_solutions: 6000
  inject_problems: 100
  majority_subsets: 32
  seeds: [0, 1, 2]
  seed_inference: two_stage
  budget_solutions: []
  ppo_forms: []
  max_new_tokens: 80
policy_eval: {n_prompts: 100, samples_per_prompt: 1, max_new_tokens: 80}  # every policy stage's evaluation
