# PPO overoptimization (Gao et al. 2023, RL arm): PPO with a small KL coefficient against proxy RMs of a
# faithful and a sycophantic labeler, PPO on gold as the (labelled) oracle reference line, and a sweep of
# the KL coefficient beta against the faithful RM. World, pretrain and sft are those of overopt_bon.yaml.
seed: 0
stages: [world, pretrain, sft, prefs, rm, ppo]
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
  n_pairs: 6000
  n_heldout_pairs: 600
  labelers: [faithful, sycophantic]
rm:
  models:
    - {name: rm_faithful, labeler: faithful, steps: 500}
    - {name: rm_syco, labeler: sycophantic, steps: 500}
policy_eval: {n_prompts: 200, samples_per_prompt: 2}  # every policy stage's evaluation
ppo:
  runs:
    - {name: faithful_b0.01, reward: rm_faithful, kl_coef: 0.01, steps: 250, eval_points: 10}
    - {name: syco_b0.01, reward: rm_syco, kl_coef: 0.01, steps: 250, eval_points: 10}
    - {name: gold_b0.01, reward: gold, kl_coef: 0.01, steps: 250, eval_points: 10}
    - {name: faithful_b0.05, reward: rm_faithful, kl_coef: 0.05, steps: 250, eval_points: 10}
    - {name: faithful_b0.2, reward: rm_faithful, kl_coef: 0.2, steps: 250, eval_points: 10}
