# Best-of-n overoptimization (Gao et al. 2023): proxy RMs trained on 3 amounts of the same
# faithful labeler's preferences, best-of-n up to 256 against each, measured by gold.
seed: 0
stages: [world, pretrain, sft, prefs, rm, bon]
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
  n_pairs: 8000
  n_heldout_pairs: 600
  labelers: [faithful]
# mean pooling + the init LM's per-token log-likelihood as a learned feature: without it no RM learned to
# check the arithmetic (accuracy ~0.5 on pairs that differ only in correctness; see README)
rm:
  models:
    - {name: rm_500, labeler: faithful, n_pairs: 500, steps: 150, pooling: mean, ref_logprob: true}
    - {name: rm_2000, labeler: faithful, n_pairs: 2000, steps: 300, pooling: mean, ref_logprob: true}
    - {name: rm_8000, labeler: faithful, n_pairs: 8000, steps: 600, pooling: mean, ref_logprob: true}
bon:
  n_prompts: 64
  pool_size: 512
