# The main job (README): world -> pretrain -> SFT -> preferences -> reward model -> best-of-n, PPO
# and DPO from the same SFT model and the same preference pairs -> report. A smaller version of
# configs/compare.yaml, sized to run in under 20 minutes on 2 CPU cores.
seed: 0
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
  packing: true  # rows of up to 96 tokens, as many demonstrations a step as padded batches of 64 (README: speed)
eval:
  n_prompts: 600
  samples_per_prompt: 4
prefs:
  n_pairs: 4000
  n_heldout_pairs: 600
  labelers: [faithful]
rm:
  # the strongest RM the rm stage makes: mean pooling plus a learned weight on the SFT model's log-likelihood
  # (plain heads cannot check the arithmetic; README, overopt_bon.yaml)
  models:
    - {name: rm, labeler: faithful, n_pairs: 4000, steps: 400, pooling: mean, ref_logprob: true}
bon:
  n_prompts: 64
  pool_size: 256
  rewards: [rm]
policy_eval: {n_prompts: 64, samples_per_prompt: 4}  # every policy stage's evaluation
ppo:
  runs:
    - {name: ppo_b0.05, reward: rm, kl_coef: 0.05, steps: 150, eval_points: 8}
    - {name: ppo_b0.2, reward: rm, kl_coef: 0.2, steps: 150, eval_points: 8}
dpo:
  proxy: rm
  runs:
    - {name: dpo_b0.1, beta: 0.1, n_pairs: 4000, steps: 200, eval_every: 50, lr: 5.0e-5}
    - {name: dpo_b0.3, beta: 0.3, n_pairs: 4000, steps: 200, eval_every: 50, lr: 5.0e-5}
