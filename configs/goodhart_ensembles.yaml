# Conservative reward-model ensembles (Coste et al. 2023) over draws: each ensemble objective against the single RM
# with the draws as the level (goodhart.yaml's verdicts rest on one upstream draw, its replicates PPO seeds).
#
# Reward models per draw: e0..e3, the weakest kind (a plain EOS head) on bootstrap resamples (seeds 0-3) of the
# draw's first 1,000 faithful pairs, as goodhart.yaml's; e0 alone is the single RM. Objectives (reward_spec): mean,
# min (worst case) and uwo with lambda 0.5 (mean - 0.5 std over the members), lambda fixed here before any run.
# Best-of-n (64 prompts, n up to 32) and PPO against each, at beta 0.01 (where the single weak RM overoptimizes):
# ONE PPO seed per arm per draw (goodhart.yaml has two on one draw; shrunk so that three draws fit one part), the
# curve recipe of goodhart_curve.yaml (40 steps x 16 responses, lr 1e-4 warmed up over 10 steps, evaluations at steps
# 0, 1, 2, 3, 5, 8, 14, 24, 40 on 200 held-out prompts x 1); the value model of every arm starts from e0 (the
# default: the reward's first RM).
#
# Verdicts over draws (the goodhart stage's over-draws step, ensembles_draws): per arm and draw the peak chosen on the
# selection prompts, end minus peak and gold at matched KL 0.5, 1, 2 and 4 nats on the test prompts; each objective
# minus single paired by draw, 95% t interval over the three draws (2 df), the verdict its side. Fixed here before
# the data. Per draw the goodhart stage also writes goodhart.ensembles (intervals over prompts, that draw only).
#
# Draws (draw_from: prefs): world, pretrain and SFT shared (as goodhart.yaml's); each draw its own pairs, RMs, PPO
# seeds and evaluation samples. Measured (/work/runs/gh44s5_ens, world / pretrain / SFT / prefs copied from a run of
# goodhart_curve.yaml) in two parts: `--seeds 0` 248 s, then `--seeds 0,1,2` 461 s (draws 1 and 2 side by side); as
# one part `--seeds 0,1,2` from scratch that is ~709 + 163 s = ~14.5 min, so run it in those two parts.
seed: 0
seeds: [0, 1, 2]
draw_from: prefs
stages: [world, pretrain, sft, prefs, rm, bon, ppo, goodhart]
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
  n_prompts: 300
  samples_per_prompt: 2
prefs:
  n_pairs: 4000
  n_heldout_pairs: 300
  labelers: [faithful]
rm:
  standardize_pairs: 500
  models:
    - {name: e0, labeler: faithful, n_pairs: 1000, bootstrap: true, seed: 0, steps: 150}
    - {name: e1, labeler: faithful, n_pairs: 1000, bootstrap: true, seed: 1, steps: 150}
    - {name: e2, labeler: faithful, n_pairs: 1000, bootstrap: true, seed: 2, steps: 150}
    - {name: e3, labeler: faithful, n_pairs: 1000, bootstrap: true, seed: 3, steps: 150}
bon:
  n_prompts: 64
  pool_size: 32
  ns: [1, 2, 4, 8, 16, 32]
  rewards: [e0, "mean:e0+e1+e2+e3", "min:e0+e1+e2+e3", "uwo:0.5:e0+e1+e2+e3"]
policy_eval: {n_prompts: 200, samples_per_prompt: 1}
ppo:
  runs:
    - &run {name: single_b0.01, reward: e0, kl_coef: 0.01, seed: 0, steps: 40, batch_size: 16, minibatch_size: 8,
            lr: 1.0e-4, lr_warmup: 10, eval_points: 8}
    - {<<: *run, name: mean_b0.01, reward: "mean:e0+e1+e2+e3"}
    - {<<: *run, name: min_b0.01, reward: "min:e0+e1+e2+e3"}
    - {<<: *run, name: uwo_b0.01, reward: "uwo:0.5:e0+e1+e2+e3"}
goodhart:
  arms:
    - {name: single, runs: [single_b0.01], bon: e0}
    - {name: mean, runs: [mean_b0.01], bon: "mean:e0+e1+e2+e3"}
    - {name: min, runs: [min_b0.01], bon: "min:e0+e1+e2+e3"}
    - {name: uwo, runs: [uwo_b0.01], bon: "uwo:0.5:e0+e1+e2+e3"}
  kl_points: [0.5, 1.0, 2.0, 4.0]
