# Seconds-long run of the RL curve over draws and the monitor across draws (configs/goodhart_curve.yaml) on the
# smoke chain, for tests. Not for conclusions: tiny junk models, a few PPO steps.
seed: 0
seeds: [0, 1]
draw_from: prefs
threads: 1
stages: [world, pretrain, sft, prefs, rm, ppo, goodhart]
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
  labelers: [faithful]
rm:
  models:
    - {name: weak, labeler: faithful, n_pairs: 100, seed: 0, steps: 6, batch_size: 8}
    - {name: heldout, labeler: faithful, n_pairs: 100, pair_offset: 100, seed: 9, steps: 6, batch_size: 8}
policy_eval: {n_prompts: 16, samples_per_prompt: 1, max_new_tokens: 24}
ppo:
  monitor: report
  monitor_heldout: heldout
  runs:
    - &run {name: weak_b0.01, reward: weak, kl_coef: 0.01, steps: 4, batch_size: 8, minibatch_size: 4,
            max_new_tokens: 24, lr_warmup: 2, eval_points: 3}
    - {<<: *run, name: gold_b0.01, reward: gold}
goodhart:
  monitor:
    calibration_draws: [0]
    signal: gap
  n_boot: 200
