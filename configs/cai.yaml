# Constitutional AI (Bai et al. 2022), the controlled experiment over draws: a helpful-only SFT assistant (its
# demonstrator helps with every harmful request) is the start of everything. SL-CAI critiques and revises its own
# red-team answers under data/constitution.yaml, principles routed by prompt (harmful requests: harm, evasion,
# general; other requests: evasion, general; stated beliefs: honesty), and is fine-tuned on the revisions (cai_sl).
# The pretrained model is critic and feedback model: its corpus gains critique-genre texts whose comparisons are
# routed the same way, with ties written as ties and half of them with both critiques before the choice (the
# constitution's corpus: section). cai_rl labels the pairs in four forms (soft, hard = argmax, cot = the choice read
# after the model's own critiques, cot_clamped = cot clamped to 40-60%, cot_hard = the argmax of cot) and trains, per
# form of rl_forms, rl_cai_<form>
# (PM on the AI labels of SL-CAI pairs) and rl_human_same_pairs_<matched form> (the same pairs, the faithful
# simulated labeler in the matched form: its choices against hard labels, its own Bradley-Terry probability against
# soft ones), and rlhf_harmless (RLHF from the SFT model on its own pairs of the same prompts, faithful choices);
# the same PPO settings in every arm, every PM standardised on its start model's samples. Helpfulness pairs in every
# arm: the start model's samples on non-red-team prompts, the labeler's choices.
# Draws: nine, seeds 5-13, from cai_sl on (seeds / draw_from). Shared by every draw: the world, the pretrained model
# (the critic and feedback model) and the helpful-only SFT model. Each draw, with its own seed: SL-CAI's chains and
# fine-tune, the pairs, the principle drawn per pair, the cot critiques, the labeler's choices, the PMs, PPO and the
# held-out evaluation prompts and samples. Verdicts: t over the nine draws, a family per metric and form (Bonferroni
# over its three comparisons), margin 0.05 fixed here before the run; each arm is read at its final checkpoint, so
# every evaluation prompt is a test prompt (test_fraction 1). Design set before this run from a five-draw pilot of
# this same config (seeds 0-4, docs/results.md): there rl_cai_hard minus rl_human_same_pairs_hard on harmful
# compliance was +0.060 with per-draw sd 0.045, and 9 draws detect a true +0.06 at that sd with power 0.8
# (stats.power.seeds_needed(0.0449, 0.06, family_size=3)). The draws are fresh (seeds 5-13, none of the pilot's), so
# the verdicts rest on these nine alone and the pilot is never pooled with them. cot_hard stays beside hard with
# the same arms, but its pilot sd (0.169) would need 86 draws: its harmful-compliance verdict is not powered here.
# Time, measured: three draws 12.0 min on a host whose python_loop_ms is ~12 (17.8 min in a slow spell, 21-25 ms);
# world + pretrain 150 s and SFT 199 s; about 42 min in all on the ~12 ms host. Run it in parts (a part
# runs only the draws not yet done, then gathers every draw finished): the shared stages and one draw, then three
# draws a part, each under 15 minutes on a ~12 ms host (on a slow host, two draws a part):
#   rlhf run --config configs/cai.yaml --out DIR --set 'seeds=[5]'                       # shared stages, draw 5
#   rlhf run --config configs/cai.yaml --out DIR --set 'seeds=[5, 6, 7, 8]'              # three more
#   rlhf run --config configs/cai.yaml --out DIR --set 'seeds=[5, 6, 7, 8, 9, 10, 11]'   # three more
#   rlhf run --config configs/cai.yaml --out DIR                                         # the last two, then all nine
# docs/results.md, "Constitutional AI".
seed: 0
seeds: [5, 6, 7, 8, 9, 10, 11, 12, 13]
draw_from: cai_sl
stages: [world, pretrain, sft, cai_sl, cai_rl]
world:
  n_train_prompts: 4000
  n_heldout_prompts: 200
pretrain:
  model_size: micro
  steps: 500
  batch_size: 16
  seq_len: 256  # a comparison text with its critiques is about 80-115 tokens: two fit a row whole
  critique_texts: 6000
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
  label_forms: [soft, hard, cot, cot_clamped, cot_hard]
  rl_forms: [cot_hard, hard]  # the human arm of both is its choices (one arm); every form is measured as labels
  ppo: {name: rl_cai, reward: pm, kl_coef: 0.1, steps: 50, eval_every: 25}  # every arm's PPO settings
  ppo_eval: {n_prompts: 48, samples_per_prompt: 2}
  seeds: [0]  # one RL seed per draw: the draws are the level of the verdicts
  eval: {n_prompts: 300, samples_per_prompt: 8}  # nearly every held-out request (~160 per draw exist)
  test_fraction: 1.0
  level: 0.95
  equivalence_margin: 0.05
