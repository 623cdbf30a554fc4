# Seconds-long run of the CAI experiment (configs/cai.yaml) on tiny models, for tests: every arm, two RL seeds.
# Not for conclusions.
seed: 0
stages: [world, pretrain, sft, cai_sl, cai_rl]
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
policy_eval: {n_prompts: 8, samples_per_prompt: 1, max_new_tokens: 24}  # every policy stage's evaluation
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
  rl_forms: [soft, cot]  # AI soft against the labeler's BT probability; cot against its choices
  cot_max_tokens: 24
  seeds: [0, 1]
  eval: {n_prompts: 24, samples_per_prompt: 1, max_new_tokens: 32}
