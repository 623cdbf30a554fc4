# The main job (README): world -> pretrain -> SFT, then five draws of preferences -> reward model -> best-of-n,
# PPO and DPO from that SFT model and each draw's preference pairs -> report. A smaller version of
# configs/compare.yaml, sized to run in under 15 minutes on 2 CPU cores.
#
# Draws (pipeline/draws.py). A draw is the chain from `prefs` on with its own seed: preference labels, RM,
# best-of-n, the PPO and DPO runs and their evaluation samples. World, pretrained base and SFT model run once
# (seed 0, in DIR/shared/) and every draw starts from them, so the verdicts are claims about the methods given
# this SFT model and these held-out prompts, with draws as a level (t over the five per-draw differences, 4 df,
# Bonferroni within the headline family). The scope is set by the time budget: a draw from SFT on costs about
# 100 s more on one thread (SFT trains 600 steps), which five draws cannot afford in 15 minutes on 2 cores; how
# much of the spread SFT and each later stage add is measured separately (docs/results.md: variance components).
# Draws 0-3 run two side by side, a process of one thread each (parallel_draws: 0); draw 4 then runs alone on
# both threads.
#
# Sizes, chosen after one pilot draw (seed 1, from SFT on, the same world and base; docs/results.md) before
# any draw of this config: PPO's gold rose 0.406 -> 0.512 by step 75 and stayed there (0.507 at 150), DPO's stayed
# at 0.40-0.41 through 200 steps, so PPO runs 100 steps and DPO 150, each evaluated at the start, the middle and
# the end; every policy is evaluated on 1,000 held-out prompts x 2 samples (about 500 test prompts after the split
# by expression / item); the RM trains 200 steps and is standardised on its first 1,000 pairs. Equivalence margin,
# written here before the data and not derived from the run: 0.05 gold, a quarter of best-of-n's SFT-to-peak gain
# on the pilot draw (gold 0.409 at n = 1 -> 0.609 at n = 32 against its RM, 32 prompts), rounded. A first run of
# six draws (docs/results.md) took about 940 s, so this config has five and the lighter standardisation.
seed: 0
seeds: [0, 1, 2, 3, 4]
draw_from: prefs
stages: [world, pretrain, sft, prefs, rm, bon, ppo, dpo]
world:
  n_train_prompts: 4000
  n_heldout_prompts: 2000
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
  n_prompts: 1000
  samples_per_prompt: 2
prefs:
  n_pairs: 4000
  n_heldout_pairs: 600
  labelers: [faithful]
rm:
  standardize_pairs: 1000
  # the strongest RM the rm stage makes: mean pooling plus a learned weight on the SFT model's log-likelihood
  # (plain heads cannot check the arithmetic; README, overopt_bon.yaml)
  models:
    - {name: rm, labeler: faithful, n_pairs: 4000, steps: 200, pooling: mean, ref_logprob: true}
bon:
  n_prompts: 32
  pool_size: 64
  ns: [1, 2, 4, 8, 16, 32, 64]
  rewards: [rm]
# How the verdicts are made (pipeline/stats/inference.py; README: reading the results), fixed before the data:
# the headline family is the main job's three questions at any KL, adjusted together at family-wise 95%; every
# other comparison (each pair within 0.5 / 1 / 2 / 4 nats, best-of-n, each method against SFT) is the secondary
# family, adjusted within itself.
verdicts:
  headline: [ppo-sft, dpo-sft, ppo-dpo]
  equivalence_margin: 0.05
policy_eval: {n_prompts: 1000, samples_per_prompt: 2}  # every policy stage's evaluation
ppo:
  runs:
    - {name: ppo_b0.05, reward: rm, kl_coef: 0.05, steps: 100, eval_every: 50}
dpo:
  proxy: rm
  runs:
    - {name: dpo_b0.1, beta: 0.1, n_pairs: 4000, steps: 150, eval_every: 75, lr: 5.0e-5}
