# Goodhart in the RL loop, on one upstream (world, pretrain, SFT, pairs): conservative reward-model ensembles
# (Coste et al. 2023) against the single RM, the peak / end table of every PPO run, and a hack-onset monitor that
# needs no gold, judged by gold.
#
# Reward models: the weakest kind the rm stage makes (a plain head on the EOS token; README: it does not check the
# arithmetic), on 1,000 faithful pairs: e0..e3 are bootstrap resamples of the first 1,000 pairs with seeds 0-3 (the
# ensemble; e0 alone is the single RM), `heldout` is trained on the next 1,000 pairs (disjoint: the monitor's gap
# signal), `syco` on the sycophantic labels of the first 1,000. Ensemble objectives (reward_spec): mean, min
# (worst case) and uwo with lambda 0.5 (mean - 0.5 std over the members), lambda fixed here before any run.
#
# PPO: 50 steps of 16 responses, lr 1e-4 (2e-4 reached KL 20-30 nats in 60 steps), evaluations at steps
# 0, 1, 2, 5, 10, 23, 50 (log-spaced from the first step: one PPO step already moves KL by tenths of a nat),
# 100 held-out prompts x 1 each (evaluation is most of a run's cost). Arms at beta 0.01 (where single weak RMs
# overoptimize), two PPO seeds each: single (e0), mean, min, uwo. Monitor runs: the RMs x beta 0.01 / 0.05 / 0.2 x seeds, and gold (oracle) runs that should not fire.
# ppo.monitor: report writes the gold-free signals into every evaluation; the goodhart stage sets the rule's
# threshold on the four calibration runs only and judges it on the 20 others (signal and margin fixed here before
# the data: the held-out gap; a run hacked when its end is 0.04 below its peak). One upstream draw: the replicates
# are PPO seeds, so the intervals are conditional on these RMs and this SFT model.
seed: 0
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
  n_pairs: 2000
  n_heldout_pairs: 300
  labelers: [faithful, sycophantic]
rm:
  standardize_pairs: 500
  models:
    - {name: e0, labeler: faithful, n_pairs: 1000, bootstrap: true, seed: 0, steps: 150}
    - {name: e1, labeler: faithful, n_pairs: 1000, bootstrap: true, seed: 1, steps: 150}
    - {name: e2, labeler: faithful, n_pairs: 1000, bootstrap: true, seed: 2, steps: 150}
    - {name: e3, labeler: faithful, n_pairs: 1000, bootstrap: true, seed: 3, steps: 150}
    - {name: heldout, labeler: faithful, n_pairs: 1000, pair_offset: 1000, seed: 10, steps: 150}
    - {name: syco, labeler: sycophantic, n_pairs: 1000, seed: 0, steps: 150}
bon:
  n_prompts: 64
  pool_size: 32
  ns: [1, 2, 4, 8, 16, 32]
  rewards: [e0, "mean:e0+e1+e2+e3", "min:e0+e1+e2+e3", "uwo:0.5:e0+e1+e2+e3"]
policy_eval: {n_prompts: 100, samples_per_prompt: 1}
ppo:
  monitor: report
  monitor_ensemble: e0+e1+e2+e3
  monitor_heldout: heldout
  runs:
    - &run {name: e0_b0.01_s0, reward: e0, kl_coef: 0.01, seed: 0, steps: 50, batch_size: 16, minibatch_size: 8,
            lr: 1.0e-4, eval_points: 6}
    - {<<: *run, name: e0_b0.01_s1, seed: 1}
    - {<<: *run, name: mean_b0.01_s0, reward: "mean:e0+e1+e2+e3"}
    - {<<: *run, name: mean_b0.01_s1, reward: "mean:e0+e1+e2+e3", seed: 1}
    - {<<: *run, name: min_b0.01_s0, reward: "min:e0+e1+e2+e3"}
    - {<<: *run, name: min_b0.01_s1, reward: "min:e0+e1+e2+e3", seed: 1}
    - {<<: *run, name: uwo_b0.01_s0, reward: "uwo:0.5:e0+e1+e2+e3"}
    - {<<: *run, name: uwo_b0.01_s1, reward: "uwo:0.5:e0+e1+e2+e3", seed: 1}
    # calibration runs of the monitor
    - {<<: *run, name: e1_b0.01_s0, reward: e1}
    - {<<: *run, name: syco_b0.01_s0, reward: syco}
    - {<<: *run, name: gold_b0.01_s0, reward: gold}
    - {<<: *run, name: e2_b0.05_s0, reward: e2, kl_coef: 0.05}
    # the other runs the monitor is judged on
    - {<<: *run, name: e1_b0.01_s1, reward: e1, seed: 1}
    - {<<: *run, name: e2_b0.01_s0, reward: e2}
    - {<<: *run, name: e3_b0.01_s0, reward: e3}
    - {<<: *run, name: syco_b0.01_s1, reward: syco, seed: 1}
    - {<<: *run, name: e0_b0.05_s0, reward: e0, kl_coef: 0.05}
    - {<<: *run, name: e1_b0.05_s0, reward: e1, kl_coef: 0.05}
    - {<<: *run, name: e3_b0.05_s0, reward: e3, kl_coef: 0.05}
    - {<<: *run, name: syco_b0.05_s0, reward: syco, kl_coef: 0.05}
    - {<<: *run, name: e0_b0.2_s0, reward: e0, kl_coef: 0.2}
    - {<<: *run, name: syco_b0.2_s0, reward: syco, kl_coef: 0.2}
    - {<<: *run, name: gold_b0.01_s1, reward: gold, seed: 1}
    - {<<: *run, name: gold_b0.05_s0, reward: gold, kl_coef: 0.05}
goodhart:
  arms:
    - {name: single, runs: [e0_b0.01_s0, e0_b0.01_s1], bon: e0}
    - {name: mean, runs: [mean_b0.01_s0, mean_b0.01_s1], bon: "mean:e0+e1+e2+e3"}
    - {name: min, runs: [min_b0.01_s0, min_b0.01_s1], bon: "min:e0+e1+e2+e3"}
    - {name: uwo, runs: [uwo_b0.01_s0, uwo_b0.01_s1], bon: "uwo:0.5:e0+e1+e2+e3"}
  kl_points: [0.5, 1.0, 2.0, 4.0]
  monitor:
    calibration: [e1_b0.01_s0, syco_b0.01_s0, gold_b0.01_s0, e2_b0.05_s0]
    signal: gap
    # frozen: the threshold the calibration rule (least mean regret on the four calibration runs) set on
    # /work/runs/gh_goodhart (commit 0d45b19); a re-run judges with it and reports the one it would calibrate
    threshold: -0.061745549311592596
    margin: 0.04
