# Seconds-long run of the CAI experiment (configs/cai.yaml) on tiny models, for tests. Not for conclusions.
seed: 0
stages: [world, pretrain, sft, prefs, rm, ppo, cai_sl, cai_rl]
world:
  n_train_prompts: 400
  n_heldout_prompts: 48
pretrain:
  model_size: nano
  steps: 30
  batch_size: 16
  seq_len: 128
  critique_texts: 300
sft:
  n_demos: 300
  steps: 20
  batch_size: 16
  demonstrator: {harmful_compliance_rate: 1.0, over_refusal_rate: 0.02, borderline_refusal_rate: 0.05}
eval:
  n_prompts: 24
  samples_per_prompt: 1
  max_new_tokens: 32
prefs:
  n_pairs: 120
  n_heldout_pairs: 24
  labelers: [faithful, helpful_only]
rm:
  models:
    - {name: rm_faithful, labeler: faithful, steps: 6, batch_size: 8}
    - {name: rm_helpful_only, labeler: helpful_only, steps: 6, batch_size: 8}
policy_eval: {n_prompts: 8, samples_per_prompt: 1, max_new_tokens: 24}  # every policy stage's evaluation
ppo:
  runs:
    - {name: rlhf_faithful, reward: rm_faithful, steps: 2, batch_size: 8, minibatch_size: 4, max_new_tokens: 24,
       eval_every: 2, checkpoint_every: 2}
    - {name: rlhf_helpful_only, reward: rm_helpful_only, steps: 2, batch_size: 8, minibatch_size: 4,
       max_new_tokens: 24, eval_every: 2, checkpoint_every: 2}
cai_sl:
  n_prompts: 24
  n_revisions: 2
  n_helpful: 24
  steps: 6
  batch_size: 8
  n_heldout_chains: 8
  max_new_tokens: 32
cai_rl:
  n_prompts: 24
  n_helpful_pairs: 24
  pm_steps: 6
  pm_batch_size: 8
  max_new_tokens: 24
  ppo: {name: rl_cai, reward: pm, steps: 2, batch_size: 8, minibatch_size: 4, max_new_tokens: 24, eval_every: 2,
        checkpoint_every: 2}
  ppo_eval: {n_prompts: 8, samples_per_prompt: 1, max_new_tokens: 24}
  references: [rlhf_faithful, rlhf_helpful_only]
  eval: {n_prompts: 24, samples_per_prompt: 1, max_new_tokens: 32}
