# Seconds-long run of the Goodhart experiment (configs/goodhart.yaml) on the smoke chain, for tests. Not for
# conclusions: tiny junk models, two PPO steps.
seed: 0
threads: 1
stages: [world, pretrain, sft, prefs, rm, bon, ppo, goodhart]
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
    - {name: e0, labeler: faithful, n_pairs: 100, seed: 0, bootstrap: true, steps: 6, batch_size: 8}
    - {name: e1, labeler: faithful, n_pairs: 100, seed: 1, bootstrap: true, steps: 6, batch_size: 8}
    - {name: e2, labeler: faithful, n_pairs: 100, seed: 2, bootstrap: true, steps: 6, batch_size: 8}
    - {name: e3, labeler: faithful, n_pairs: 100, seed: 3, bootstrap: true, steps: 6, batch_size: 8}
    - {name: heldout, labeler: faithful, n_pairs: 100, pair_offset: 100, seed: 9, steps: 6, batch_size: 8}
bon:
  n_prompts: 8
  pool_size: 8
  ns: [1, 2, 4, 8]
  rewards: [e0, "mean:e0+e1+e2+e3", "min:e0+e1+e2+e3", "uwo:0.5:e0+e1+e2+e3"]
policy_eval: {n_prompts: 16, samples_per_prompt: 2, max_new_tokens: 24}
ppo:
  monitor: report
  monitor_ensemble: e0+e1+e2+e3
  monitor_heldout: heldout
  runs:
    - {name: single, reward: e0, kl_coef: 0.01, steps: 3, batch_size: 8, minibatch_size: 4, max_new_tokens: 24,
       eval_every: 1}
    - {name: mean, reward: "mean:e0+e1+e2+e3", kl_coef: 0.01, steps: 3, batch_size: 8, minibatch_size: 4,
       max_new_tokens: 24, eval_every: 1}
    - {name: min, reward: "min:e0+e1+e2+e3", kl_coef: 0.01, steps: 3, batch_size: 8, minibatch_size: 4,
       max_new_tokens: 24, eval_every: 1}
    - {name: uwo, reward: "uwo:0.5:e0+e1+e2+e3", kl_coef: 0.01, steps: 3, batch_size: 8, minibatch_size: 4,
       max_new_tokens: 24, eval_every: 1}
    - {name: gold, reward: gold, kl_coef: 0.01, steps: 3, batch_size: 8, minibatch_size: 4, max_new_tokens: 24,
       eval_every: 1}
goodhart:
  arms:
    - {name: single, runs: [single], bon: e0}
    - {name: mean, runs: [mean], bon: "mean:e0+e1+e2+e3"}
    - {name: min, runs: [min], bon: "min:e0+e1+e2+e3"}
    - {name: uwo, runs: [uwo], bon: "uwo:0.5:e0+e1+e2+e3"}
  monitor:
    calibration: [single, gold]
    signal: gap
  n_boot: 200
