# The smoke chain on a preference dataset from disk: data/prefs_example.jsonl, in TRL's format
# (prompt, chosen, rejected; scripts/make_prefs_example.py), instead of the simulated labelers. No gold then: the
# summary and report show proxy, KL and the proxy-judged win rate against SFT, and say why
# (pipeline/external_prefs.py). best-of-n reports by gold and is refused here. Seconds long; not for conclusions.
seed: 0
stages: [world, pretrain, sft, prefs, rm, dpo]
world:
  n_train_prompts: 400
  n_heldout_prompts: 48
pretrain:
  model_size: nano
  steps: 40
  batch_size: 32
sft:
  n_demos: 400
  steps: 40
  batch_size: 16
eval:
  n_prompts: 48
  samples_per_prompt: 2
  max_new_tokens: 40
prefs:
  dataset: data/prefs_example.jsonl  # a save_to_disk directory works too
  n_heldout_pairs: 48  # the dataset's last rows (at most a fifth), kept for the RMs' held-out accuracy
rm:
  models:
    - {name: rm_a, labeler: dataset, steps: 10, batch_size: 8}
policy_eval: {n_prompts: 8, samples_per_prompt: 2}  # every policy stage's evaluation
dpo:
  proxy: rm_a
  margin_pairs: 64
  runs:
    - {name: dpo_a, labeler: dataset, beta: 0.1, steps: 16, batch_size: 8, eval_every: 8, lr: 5.0e-4}
