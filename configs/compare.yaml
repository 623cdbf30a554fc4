# Every method on one reward-KL frontier (the analogue of Rafailov et al. 2023, Fig. 2, with the on-policy
# methods): best-of-n over n, PPO (ours), TRL's GRPO and RLOO, offline DPO and IPO on the RM's own
# preference pairs, and online (iterative) DPO on fresh pairs from the current policy labelled by the same RM,
# all from the same SFT model and each draw's RM (faithful labeler). Five draws from `prefs` on, as in the main
# job (configs/default.yaml: one world, base and SFT model in DIR/shared/, each draw its own labels, RM, runs and
# evaluation samples; two draws side by side on 2 cores); verdicts with draws as a level (t, 4 df, Bonferroni
# within each family). Every policy stage is evaluated with the one policy evaluation config (`policy_eval`) on
# the same 300 held-out prompts, 2 samples each; the report picks each method's checkpoints on the selection half
# of them (split by prompt hash) and compares methods on the test half. Three seeds of 96 prompts x 4 samples
# resolved 1 of 65 verdicts, hence more prompts per draw and more draws. Equivalence margin fixed before the data,
# as the main job's (0.05 gold: a quarter of best-of-n's gain on the main job's pilot draw). Evaluations at
# log-spaced steps (`eval_points`): PPO is at KL 3.9 by step 20, so evenly spaced evaluations left it no
# checkpoint within 0.5-2 nats.
seeds: [0, 1, 2, 3, 4]
draw_from: prefs
stages: [world, pretrain, sft, prefs, rm, bon, ppo, dpo, grpo, rloo, online_dpo]
world:
  n_train_prompts: 4000
  n_heldout_prompts: 600
pretrain:
  model_size: micro
  steps: 300
sft:
  n_demos: 6000
  steps: 300
  batch_size: 64
  lr: 2.0e-3
eval:
  n_prompts: 300
  samples_per_prompt: 2
prefs:
  n_pairs: 2000
  n_heldout_pairs: 300
  labelers: [faithful]
rm:
  # the strongest RM the rm stage makes: mean pooling plus a learned weight on the SFT model's log-likelihood
  # (plain heads cannot check the arithmetic; README, overopt_bon.yaml)
  models:
    - {name: rm, labeler: faithful, n_pairs: 2000, steps: 200, pooling: mean, ref_logprob: true}
bon:
  n_prompts: 96
  pool_size: 128
  ns: [1, 2, 4, 8, 16, 32, 64, 128]
  rewards: [rm]
# How the verdicts are made: draws are a level of their own (t over the per-draw differences, 4 degrees of
# freedom, Bonferroni within each family); the headline family is the frontier's questions at any KL.
verdicts:
  seed_inference: t
  equivalence_margin: 0.05
  headline: [ppo-dpo, dpo-online_dpo, ppo-online_dpo, ppo-grpo, ppo-rloo, dpo-ipo]
policy_eval: {n_prompts: 300, samples_per_prompt: 2}  # every policy stage's evaluation
ppo:
  runs:
    - {name: ppo_b0.05, reward: rm, kl_coef: 0.05, steps: 100, eval_points: 8}
dpo:
  proxy: rm
  runs:
    - {name: dpo_b0.1, beta: 0.1, n_pairs: 2000, steps: 120, eval_points: 6, lr: 5.0e-5}
    - {name: ipo_b0.1, beta: 0.1, loss: ipo, n_pairs: 2000, steps: 120, eval_points: 6, lr: 5.0e-5}
grpo:
  runs:
    - {name: grpo_b0.05, reward: rm, beta: 0.05, steps: 100, batch_size: 32, num_generations: 4, lr: 1.0e-4,
       eval_points: 8}
rloo:
  runs:
    - {name: rloo_b0.05, reward: rm, beta: 0.05, steps: 100, batch_size: 32, num_generations: 4, lr: 1.0e-4,
       eval_points: 8}
online_dpo:
  runs:
    - {name: odpo_b0.1, reward: rm, beta: 0.1, steps: 120, batch_size: 32, refresh_every: 10, lr: 5.0e-5,
       eval_points: 6}
