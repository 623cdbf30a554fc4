# The RL overoptimization curve by reward-model size over draws (Gao et al. 2023: RMs of several sizes, each from a
# pretrained LM of its own size, the policy fixed).
#
# Sizes: nano (0.14M parameters), micro (0.54M: the policy's own size) and small (2.4M), 17x from the smallest to
# the largest. Each RM starts from an LM pretrained with the same recipe on the same corpus and tokenizer, seed and
# data order: micro is the pretrain stage's model, nano and small the lm_sizes stage's (trained once, before
# draw_from, shared by every draw). None starts from SFT, so the three differ only in size. Each is the weakest kind
# (a plain EOS head) on the same 1,000 faithful pairs of its draw (same seed, 150 steps, lr 3e-4): only the size
# varies within a draw.
#
# PPO: one run per size per draw at beta 0.01 (where the weak RMs of goodhart_curve.yaml overoptimize), the curve
# recipe of goodhart_curve.yaml (40 steps x 16 responses, lr 1e-4 warmed up over 10 steps, evaluations at steps 0,
# 1, 2, 3, 5, 8, 14, 24, 40 on 200 held-out prompts x 1), with the value model initialised from SFT for every size
# (value_init: sft; the default, the reward's RM, would make the critic's size vary with the RM's). The goodhart
# stage's over-draws step gives the peak / end table by RM size, the Gao fits or their "no fit", and each RM's
# held-out pair accuracy by size (the instrument: does the bigger RM fit better?).
#
# Draws (draw_from: prefs): world, pretrain, lm_sizes and SFT shared (world / pretrain / SFT as goodhart.yaml's and
# goodhart_curve.yaml's); each draw its own pairs, RMs, PPO seed and evaluation samples. Sized in two parts of under
# 15 minutes on 2 cores: `--seeds 0` (the shared stages and draw 0), then `--seeds 0,1,2` (draws 1 and 2 side by
# side; draw 0 reused) - the over-draws tables come from the second. Measured (/work/runs/gh44s5_sizes, world /
# pretrain / SFT / prefs copied from a run of goodhart_curve.yaml): part 1 613 s (lm_sizes 360 s), part 2 353 s; from
# scratch part 1 is ~776 s.
seed: 0
seeds: [0, 1, 2]
draw_from: prefs
stages: [world, pretrain, lm_sizes, sft, prefs, rm, ppo, goodhart]
world:
  n_train_prompts: 4000
  n_heldout_prompts: 600
pretrain:
  model_size: micro
  steps: 500
lm_sizes:
  sizes: [nano, small]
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
    - {name: nano, labeler: faithful, n_pairs: 1000, seed: 0, steps: 150, init: "pretrain:nano"}
    - {name: micro, labeler: faithful, n_pairs: 1000, seed: 0, steps: 150, init: pretrain}
    - {name: small, labeler: faithful, n_pairs: 1000, seed: 0, steps: 150, init: "pretrain:small"}
policy_eval: {n_prompts: 200, samples_per_prompt: 1}
ppo:
  runs:
    - &run {name: nano_b0.01, reward: nano, kl_coef: 0.01, seed: 0, steps: 40, batch_size: 16, minibatch_size: 8,
            lr: 1.0e-4, lr_warmup: 10, eval_points: 8, value_init: sft}
    - {<<: *run, name: micro_b0.01, reward: micro}
    - {<<: *run, name: small_b0.01, reward: small}
goodhart: {}
