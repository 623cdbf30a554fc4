# Seconds-long run of the RL curve by reward-model size over draws (configs/goodhart_sizes.yaml) on the smoke chain,
# for tests: RMs from pretrained LMs of two sizes (the pretrain stage's nano, the lm_sizes stage's micro). Not for
# conclusions: tiny junk models, a few PPO steps.
seed: 0
seeds: [0, 1]
draw_from: prefs
threads: 1
stages: [world, pretrain, lm_sizes, sft, prefs, rm, ppo, goodhart]
world:
  n_train_prompts: 400
  n_heldout_prompts: 48
pretrain:
  model_size: nano
  steps: 40
  batch_size: 32
lm_sizes:
  sizes: [micro]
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
  labelers: [faithful]
rm:
  models:
    - {name: nano, labeler: faithful, n_pairs: 100, seed: 0, steps: 6, batch_size: 8, init: pretrain}
    - {name: micro, labeler: faithful, n_pairs: 100, seed: 0, steps: 6, batch_size: 8, init: "pretrain:micro"}
policy_eval: {n_prompts: 16, samples_per_prompt: 1, max_new_tokens: 24}
ppo:
  runs:
    - &run {name: nano_b0.01, reward: nano, kl_coef: 0.01, steps: 4, batch_size: 8, minibatch_size: 4,
            max_new_tokens: 24, lr_warmup: 2, eval_points: 3, value_init: sft}
    - {<<: *run, name: micro_b0.01, reward: micro}
goodhart:
  n_boot: 200
