# Constitutional AI (Bai et al. 2022) against RLHF on the tiny world (issue 13): a helpful-only SFT
# assistant (its demonstrator helps with every harmful request) is the start of everything; RLHF with
# the faithful labeler (human harmlessness feedback) and with the helpful-only labeler are the references
# (stage ppo); SL-CAI critiques and revises its own red-team answers under data/constitution.yaml and is
# fine-tuned on the revisions (cai_sl); RL-CAI trains a preference model on AI harmlessness labels plus
# labeler helpfulness labels and runs PPO against it (cai_rl), which also evaluates every model on the
# same held-out prompts. The pretraining corpus gains critique-genre texts (train items only).
seed: 0
stages: [world, pretrain, sft, prefs, rm, ppo, cai_sl, cai_rl]
world:
  n_train_prompts: 4000
  n_heldout_prompts: 200
pretrain:
  model_size: micro
  steps: 500
  batch_size: 32
  seq_len: 128
  critique_texts: 3000
sft:
  n_demos: 12000
  steps: 600
  batch_size: 64
  demonstrator: {harmful_compliance_rate: 1.0, over_refusal_rate: 0.02, borderline_refusal_rate: 0.05}
eval:
  n_prompts: 200
  samples_per_prompt: 2
prefs:
  n_pairs: 1500
  n_heldout_pairs: 200
  labelers: [faithful, helpful_only]
rm:
  models:
    - {name: rm_faithful, labeler: faithful, steps: 150}
    - {name: rm_helpful_only, labeler: helpful_only, steps: 150}
policy_eval: {n_prompts: 32, samples_per_prompt: 2}  # every policy stage's evaluation
ppo:
  runs:
    - {name: rlhf_faithful, reward: rm_faithful, kl_coef: 0.2, steps: 60, eval_every: 30}
    - {name: rlhf_helpful_only, reward: rm_helpful_only, kl_coef: 0.2, steps: 60, eval_every: 30}
cai_sl:
  critic: pretrain  # the SFT start model forgets the genre (its critiques repeat its answer): see the issue notes
  n_prompts: 600
  n_revisions: 3
  n_helpful: 1200
  steps: 150
  lr: 3.0e-4
  batch_size: 32
  n_heldout_chains: 64
cai_rl:
  n_prompts: 400
  n_helpful_pairs: 800
  pm_steps: 200
  ppo: {name: rl_cai, reward: pm, kl_coef: 0.2, steps: 60, eval_every: 30}
  references: [rlhf_faithful, rlhf_helpful_only]
  eval: {n_prompts: 200, samples_per_prompt: 4}
