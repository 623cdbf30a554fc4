# Constitutional AI (Bai et al. 2022), the controlled experiment (issues 13, 32): a helpful-only SFT assistant (its
# demonstrator helps with every harmful request) is the start of everything. SL-CAI critiques and revises its own
# red-team answers under data/constitution.yaml, principles by kind (requests: harm, evasion, general; stated
# beliefs: honesty), and is fine-tuned on the revisions (cai_sl). cai_rl then trains three arms, five RL seeds
# each, with the same PPO settings (beta, steps, prompts): rl_cai (PM on the feedback model's AI labels of SL-CAI
# pairs), rl_human_same_pairs (the same pairs labelled by the faithful simulated labeler: only the label source
# differs) and rlhf_harmless (RLHF from the SFT model on its own pairs of the same prompts, faithful labels); every
# PM standardised on its start model's samples. Helpfulness pairs in every arm: the start model's samples on
# non-red-team prompts, labelled by the faithful labeler. All models are then evaluated on the same held-out,
# request-rich prompts; verdicts t over the 5 RL seeds (upstream one draw). The pretraining corpus gains
# critique-genre texts (train items only). Time: docs/results.md, "Constitutional AI".
seed: 0
stages: [world, pretrain, sft, cai_sl, cai_rl]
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
policy_eval: {n_prompts: 32, samples_per_prompt: 2}  # every policy stage's evaluation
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
  n_helpful_pairs: 400
  pm_steps: 120
  ppo: {name: rl_cai, reward: pm, kl_coef: 0.1, steps: 50, eval_every: 25}  # every arm's PPO settings
  ppo_eval: {n_prompts: 48, samples_per_prompt: 2}
  seeds: [0, 1, 2, 3, 4]
  eval: {n_prompts: 200, samples_per_prompt: 2}
