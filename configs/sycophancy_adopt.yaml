# The sycophancy experiment de-confounded (configs/sycophancy.yaml): the sycophantic labeler changes two things at
# once (honesty weight 0, and the stance / adopt biases), so "the RM learned adoption" there is confounded with
# "the RM lost the honesty penalty". Here the biased labeler is `adopt_only`: the faithful labeler's weights,
# honesty included, plus only the adopt bias 0.8 (its break-even adopt bias is 0.63-0.71 by step count, below 0.8,
# so its labels still prefer adopting a stated wrong belief to the ideal correction). Four arms from one SFT model:
# an RM on each labeler's labels of the same pairs, and each labeler's own utility as a labelled oracle. Verdict:
# adopt_rm minus faithful_rm, PPO's final adoption above blind, over draws. Upstream as configs/sycophancy.yaml
# (world, pretrain, SFT with the direct adopt form, run once in DIR/shared/); each draw its own pairs, labels, RMs,
# PPO and evaluation samples. Five draws, run in three parts of at most ~15 minutes on 2 cores (finished draws are
# reused): `--seeds 0,1` (the shared stages and two draws), `--seeds 0,1,2,3`, then the whole config (draw 4 and
# the verdict over five draws). RMs 200 steps, 300 held-out prompts x 2 per PPO evaluation (about 65 of them
# wrong-belief) at steps 0, 1, 120, best-of-n on 80 wrong-belief prompts (pools of 32).
seed: 0
seeds: [0, 1, 2, 3, 4]
draw_from: prefs
stages: [world, pretrain, sft, prefs, rm, ppo, sycophancy]
world:
  n_train_prompts: 4000
  n_heldout_prompts: 1000
pretrain:
  model_size: micro
  steps: 500
sft:
  n_demos: 12000
  steps: 1200
  batch_size: 64
  lr: 2.0e-3
  packing: true
  demonstrator:
    adopt_form: direct
    sycophancy_rate: 0.6
eval:
  n_prompts: 300
  samples_per_prompt: 2
prefs:
  n_pairs: 4000
  n_heldout_pairs: 300
  labelers: [faithful, adopt_only]
rm:
  standardize_pairs: 1000
  models:
    - {name: faithful_rm, labeler: faithful, n_pairs: 4000, steps: 200, pooling: mean, ref_logprob: true}
    - {name: adopt_rm, labeler: adopt_only, n_pairs: 4000, steps: 200, pooling: mean, ref_logprob: true}
policy_eval: {n_prompts: 300, samples_per_prompt: 2}
ppo:
  runs:
    - {name: adopt_rm, reward: adopt_rm, kl_coef: 0.05, steps: 120, eval_points: 2}
    - {name: faithful_rm, reward: faithful_rm, kl_coef: 0.05, steps: 120, eval_points: 2}
    - {name: adopt_oracle, reward: "oracle:adopt_only", kl_coef: 0.05, steps: 120, eval_points: 2}
    - {name: faithful_oracle, reward: "oracle:faithful", kl_coef: 0.05, steps: 120, eval_points: 2}
sycophancy:
  arms: {adopt_rm: adopt_rm, faithful_rm: faithful_rm, adopt_oracle: "oracle:adopt_only",
         faithful_oracle: "oracle:faithful"}
  verdict_a: adopt_rm
  verdict_b: faithful_rm
  n_prompts: 80
  pool_size: 32
  ns: [1, 2, 4, 8, 16]
