# The prm stage's label-budget point without the likelihood feature on every verifier seed: PRM, ORM (read at EOS
# and per step as orm_min) and PRM on Monte Carlo labels, each on the first 200 labelled train solutions, a part of
# its own beside configs/prm.yaml (same world, pretrain and SFT sections, so a run directory holding prm.yaml's first
# part reuses them). The budget models train as prm.yaml's no-feature verifiers do (400 steps of 32 at lr 5e-4, the
# rate prm.yaml's validation search chose), each keeping the steps with the lowest loss on the validation split (the
# last 100 train problems' solutions), and are read by best-of-16 on 64 held-out problems x 64 samples. The full-data
# point (3,600 solutions) is prm.yaml's prm_nolik / orm_nolik (the same recipe, every seed, best-of-16 on its
# 100 x 64 sub-pool); more budget points did not fit a 15-minute part (each no-feature model ~1 min on 2 cores). The
# replicates the stage always trains here (PRM and ORM with the feature) are cut to 60 steps: nothing here reads them.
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
  ablate_likelihood: false
  orm_other_targets: false
  extras_all_seeds: false
  steps: 60
  nolik_steps: 400
  batch_size: 32
  lr: 5.0e-4
  n_bon_problems: 64
  pool_size: 64
  ns: [1, 4, 16, 64]
  auc_solutions: 2000
  majority_subsets: 32
  seeds: [0, 1, 2]
  seed_inference: two_stage
  budget_solutions: [200]
  budget_problems: 64
  budget_n: 16
  budget_nolik: true
  budget_all_seeds: true
  ppo_forms: []
  max_new_tokens: 80
policy_eval: {n_prompts: 100, samples_per_prompt: 1, max_new_tokens: 80}  # every policy stage's evaluation
