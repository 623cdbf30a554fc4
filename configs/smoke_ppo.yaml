# Seconds-long PPO on the smoke chain (tiny junk models), for tests and a first look. Not for conclusions.
seed: 0
threads: 1  # one torch thread: several threads on a shared 2-core machine ran ~10x slower
stages: [world, pretrain, sft, prefs, rm, ppo]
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
policy_eval: {n_prompts: 16, samples_per_prompt: 2, max_new_tokens: 24}  # every policy stage's evaluation
ppo:
  runs:
    - {name: ppo_a, reward: rm_a, steps: 4, batch_size: 8, minibatch_size: 4, max_new_tokens: 24,
       eval_every: 2, checkpoint_every: 2}
