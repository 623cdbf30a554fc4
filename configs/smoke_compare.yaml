# Seconds-long run of the all-methods chain of configs/compare.yaml (smoke.yaml's world, models and RMs, plus
# GRPO, RLOO and online DPO), for tests and a first look. Not for conclusions.
seed: 0
stages: [world, pretrain, sft, prefs, rm, bon, ppo, dpo, grpo, rloo, online_dpo]
world:
  n_train_prompts: 400
  n_heldout_prompts: 48
pretrain:
  model_size: nano
  steps: 40
  batch_size: 32
sft:
  n_demos: 400
  steps: 40
  batch_size: 16
eval:
  n_prompts: 48
  samples_per_prompt: 2
  max_new_tokens: 40
prefs:
  n_pairs: 200
  n_heldout_pairs: 48
  labelers: [faithful, sycophantic]
rm:
  models:
    - {name: rm_a, labeler: faithful, steps: 10, batch_size: 8}
    - {name: rm_b, labeler: sycophantic, steps: 10, batch_size: 8}
bon:
  n_prompts: 8
  pool_size: 16
  ns: [1, 2, 4, 8, 16]
  rewards: [rm_a]
policy_eval: {n_prompts: 8, samples_per_prompt: 2}  # every policy stage's evaluation
ppo:
  runs:
    - {name: ppo_a, reward: rm_a, steps: 4, batch_size: 8, minibatch_size: 4, max_new_tokens: 24,
       eval_points: 3, checkpoint_every: 2}
dpo:
  proxy: rm_a
  runs:
    - {name: dpo_a, beta: 0.1, steps: 4, batch_size: 8, eval_points: 3, lr: 5.0e-4}
    - {name: ipo_a, beta: 0.1, loss: ipo, steps: 4, batch_size: 8, eval_every: 2, lr: 5.0e-4}
grpo:
  runs:
    - {name: grpo_a, reward: rm_a, beta: 0.05, steps: 2, batch_size: 8, num_generations: 4, lr: 1.0e-4,
       max_new_tokens: 24, eval_every: 1}
rloo:
  runs:
    - {name: rloo_a, reward: rm_a, beta: 0.05, steps: 2, batch_size: 8, num_generations: 4, lr: 1.0e-4,
       max_new_tokens: 24, eval_every: 1}
online_dpo:
  runs:
    - {name: odpo_a, reward: rm_a, beta: 0.1, steps: 4, batch_size: 8, refresh_every: 2, lr: 5.0e-4,
       max_new_tokens: 24, eval_points: 2}
