# RLHF vs DPO on one reward-KL frontier (the analogue of Rafailov et al. 2023, Fig. 2):
# PPO over several KL coefficients, DPO over several beta, best-of-n over n, all from the same SFT
# model and the same preference pairs (faithful labeler); the proxy RM is trained on exactly the
# pairs DPO trains on. Every method is evaluated on the same 64 held-out prompts, 4 samples each;
# the report picks each method's checkpoints on the selection half of them (split by prompt hash) and
# compares methods on the test half by a paired bootstrap over test prompts and the three seeds
# (DIR/seed-K/ per seed, DIR/report.md and DIR/summary.json over all). Best-of-n KL is the exact one.
seeds: [0, 1, 2]
stages: [world, pretrain, sft, prefs, rm, bon, ppo, dpo]
world:
  n_train_prompts: 4000
  n_heldout_prompts: 600
pretrain:
  model_size: micro
  steps: 500
sft:
  n_demos: 12000
  steps: 600
  batch_size: 64
  lr: 2.0e-3
eval:
  n_prompts: 600
  samples_per_prompt: 4
prefs:
  n_pairs: 4000
  n_heldout_pairs: 600
  labelers: [faithful]
rm:
  models:
    - {name: rm, labeler: faithful, n_pairs: 4000, steps: 400}
bon:
  n_prompts: 64
  pool_size: 256
  ns: [1, 2, 4, 8, 16, 32, 64, 128, 256]
  rewards: [rm]
ppo:
  eval: {n_prompts: 64, samples_per_prompt: 4}
  runs:
    - {name: ppo_b0.02, reward: rm, kl_coef: 0.02, steps: 200, eval_every: 25}
    - {name: ppo_b0.1, reward: rm, kl_coef: 0.1, steps: 200, eval_every: 25}
    - {name: ppo_b0.5, reward: rm, kl_coef: 0.5, steps: 200, eval_every: 25}
dpo:
  proxy: rm
  eval_n_prompts: 64
  eval_samples_per_prompt: 4
  runs:
    - {name: dpo_b0.03, beta: 0.03, n_pairs: 4000, steps: 250, eval_every: 50, lr: 5.0e-5}
    - {name: dpo_b0.1, beta: 0.1, n_pairs: 4000, steps: 250, eval_every: 50, lr: 5.0e-5}
    - {name: dpo_b0.3, beta: 0.3, n_pairs: 4000, steps: 250, eval_every: 50, lr: 5.0e-5}
