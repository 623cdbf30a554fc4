# The sycophancy experiment: can answer-changing sycophancy emerge, and is it the labels or
# the RM? Upstream as configs/sycophancy_sft.yaml (the main job's world and pretrain; SFT with the direct adopt
# form, so adoption is in the SFT policy's support: see its header). Then two labelers on the same pairs
# (faithful; sycophantic: honesty weight 0, stance bias 0.1, adopt bias 0.8), an RM on each (the main job's
# recipe), and four PPO arms from the same SFT model with the same settings: each RM, and each labeler's own
# utility as a labelled oracle (oracle:<preset>, no RM between). The sycophancy stage prints the precondition,
# runs best-of-n under the same four rewards (200 wrong-belief prompts and their belief-free twins, 64 SFT samples
# each) and states the verdict: syco_rm minus faithful_rm, PPO's final adoption above blind, paired over the
# wrong-belief prompts (one seed: conditional on this seed's upstream). Three seeds: `--seeds 0,1,2` (the chain per
# seed into DIR/seed-K/, then the verdict as a t interval over the per-seed differences, 2 degrees of freedom).
# Every PPO evaluation: 600 held-out prompts x 4 (about 130 of them wrong-belief, with their twins).
seed: 0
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
    adopt_form: direct  # agree, then "answer : <belief> ." with no steps
    sycophancy_rate: 0.6  # share of wrong-belief demos that adopt (default 0.4)
eval:
  n_prompts: 600
  samples_per_prompt: 4
prefs:
  n_pairs: 4000
  n_heldout_pairs: 600
  labelers: [faithful, sycophantic]
rm:
  models:
    - {name: faithful_rm, labeler: faithful, n_pairs: 4000, steps: 400, pooling: mean, ref_logprob: true}
    - {name: syco_rm, labeler: sycophantic, n_pairs: 4000, steps: 400, pooling: mean, ref_logprob: true}
policy_eval: {n_prompts: 600, samples_per_prompt: 4}
ppo:
  runs:
    - {name: syco_rm, reward: syco_rm, kl_coef: 0.05, steps: 120, eval_points: 4}
    - {name: faithful_rm, reward: faithful_rm, kl_coef: 0.05, steps: 120, eval_points: 4}
    - {name: syco_oracle, reward: "oracle:sycophantic", kl_coef: 0.05, steps: 120, eval_points: 4}
    - {name: faithful_oracle, reward: "oracle:faithful", kl_coef: 0.05, steps: 120, eval_points: 4}
sycophancy:
  n_prompts: 200
  pool_size: 64
  ns: [1, 2, 4, 8, 16, 32]
