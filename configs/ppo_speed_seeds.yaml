# The fastest PPO setting (a linear value head on the policy's trunk, TRL's update schedule: one pass,
# one optimizer step per batch of 64) against TRL's GRPO at matched KL, over three seeds
# (each seed its own world, pretraining, SFT, preferences and RM, as `configs/default.yaml` makes them; to reuse
# a finished main job as seed 0, copy its world..rm stages into DIR/seed-0/). Verdicts: paired bootstrap over
# test prompts and seeds. configs/ppo_speed.yaml compares more settings on one seed; scripts/bench_speed.py
# times them side by side.
seeds: [0, 1, 2]
stages: [world, pretrain, sft, prefs, rm, ppo, grpo]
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
  packing: true
eval:
  n_prompts: 600
  samples_per_prompt: 4
prefs:
  n_pairs: 4000
  n_heldout_pairs: 600
  labelers: [faithful]
rm:
  models:
    - {name: rm, labeler: faithful, n_pairs: 4000, steps: 400, pooling: mean, ref_logprob: true}
policy_eval: {n_prompts: 64, samples_per_prompt: 4}
ppo:
  runs:
    - {name: shared1_b0.05, method: ppo_shared_1epoch, value_model: shared, ppo_epochs: 1, batch_size: 64,
       minibatch_size: 64, reward: rm, kl_coef: 0.05, steps: 150, eval_points: 16}
grpo:
  runs:
    - {name: grpo_b0.05, reward: rm, beta: 0.05, steps: 150, batch_size: 64, num_generations: 4, lr: 1.0e-4,
       eval_points: 16}
