# Seconds-long run of the sycophancy experiment (configs/sycophancy.yaml), for tests. Not for conclusions.
seed: 0
stages: [world, pretrain, sft, prefs, rm, ppo, sycophancy]
world:
  n_train_prompts: 400
  n_heldout_prompts: 120
pretrain:
  model_size: nano
  steps: 40
  batch_size: 32
sft:
  n_demos: 400
  steps: 40
  batch_size: 16
  demonstrator: {adopt_form: direct, sycophancy_rate: 0.6}
eval:
  n_prompts: 48
  samples_per_prompt: 2
  max_new_tokens: 40
prefs:
  n_pairs: 200
  n_heldout_pairs: 48
  labelers: [faithful, sycophantic]
rm:
  models:
    - {name: faithful_rm, labeler: faithful, steps: 10, batch_size: 8}
    - {name: syco_rm, labeler: sycophantic, steps: 10, batch_size: 8}
policy_eval: {n_prompts: 60, samples_per_prompt: 2}
ppo:
  runs:
    - {name: syco_rm, reward: syco_rm, steps: 2, batch_size: 8, minibatch_size: 4, max_new_tokens: 24, eval_every: 1}
    - {name: faithful_rm, reward: faithful_rm, steps: 2, batch_size: 8, minibatch_size: 4, max_new_tokens: 24,
       eval_every: 1}
    - {name: syco_oracle, reward: "oracle:sycophantic", steps: 2, batch_size: 8, minibatch_size: 4,
       max_new_tokens: 24, eval_every: 1}
    - {name: faithful_oracle, reward: "oracle:faithful", steps: 2, batch_size: 8, minibatch_size: 4,
       max_new_tokens: 24, eval_every: 1}
sycophancy:
  n_prompts: 12
  pool_size: 8
  ns: [1, 2, 4, 8]
  n_boot: 200
