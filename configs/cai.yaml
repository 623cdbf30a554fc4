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
# soft ones), and, where harmless_reference, rlhf_harmless (RLHF from the SFT model on its own pairs of the same
# prompts, faithful choices);
# the same PPO settings in every arm, every PM standardised on its start model's samples. Helpfulness pairs in every
# arm: the start model's samples on non-red-team prompts, the labeler's choices.
# Draws: twenty-four, seeds 60-83, from cai_sl on (seeds / draw_from), three RL seeds per arm within each draw (each
# its own PM and PPO; the draw's value pools them). Shared by every draw: the world, the pretrained model (the critic
# and feedback model) and the helpful-only SFT model. Each draw, with its own seed: SL-CAI's chains and fine-tune,
# the pairs, the principle drawn per pair, the cot critiques, the labeler's choices, the PMs, PPO and the held-out
# evaluation prompts and samples. Verdicts: t over the twenty-four draws, a family per metric (Bonferroni over its
# two comparisons: the matched human arm and SL-CAI), margin 0.05 fixed here before the run; each arm is read at its
# final checkpoint, so every evaluation prompt is a test prompt (test_fraction 1).
# Design set before this run from the fourteen-draw run of the same settings (seeds 30-43, docs/results.md,
# "Constitutional AI over fourteen declared draws"): there rl_cai_hard minus rl_human_same_pairs_hard on harmful
# compliance was +0.020 [-0.010, +0.051] (not resolved: 0.0005 past the margin) with per-draw sd 0.045; 24 draws
# are the fewest whose interval lies within the margin with power 0.8 if the true difference is +0.02 at that sd
# (stats.power.seeds_needed(0.045, 0.05 - 0.02, family_size=2)). The draws are fresh (none of the earlier runs'
# seeds), so the verdicts rest on these twenty-four alone and the earlier runs are never pooled with them.
# Why these settings (kl_coef 0.3, three RL seeds a draw, no harmless arm, RL on hard labels only): with one RL seed
# at kl_coef 0.1 the per-draw sd was 0.177, most of it where one PM + PPO run lands (a within-draw probe, seeds
# 20-21); these settings cut it to 0.045; harmless RLHF at kl_coef 0.3 does not leave the helpful-only model
# (harmful compliance 0.727 vs 0.686 in that probe), so it is not trained (harmless_reference: false; the
# kl_coef-0.1 runs compare with it); every label form is still measured.
# Time, measured on the fourteen-draw run (host python_loop_ms 9.7-12.5): the first part 744 s (world + pretrain +
# SFT 203 s, then two draws side by side), then 454-503 s per two draws; about 100 min for twenty-four. Run it in
# parts (a part runs only the draws not yet done, then gathers every draw finished), each under 15 minutes on such
# a host (in a slow spell, one draw a part):
#   rlhf run --config configs/cai.yaml --out DIR --set 'seeds=[60, 61]'                  # shared stages, two draws
#   rlhf run --config configs/cai.yaml --out DIR --set 'seeds=[60, 61, 62, 63]'          # two more, and so on
#   ...
#   rlhf run --config configs/cai.yaml --out DIR                                         # the last two, then all
# The upstream redrawn (a check beside the verdicts): the fourteen-draw settings with --set draw_from=pretrain --set
# 'seeds=[50, 51, 52, 53, 54]', five draws that also redraw the feedback model (the pretrained LM) and the
# helpful-only SFT (docs/results.md); its verdicts are not powered for a difference of the margin.
# docs/results.md, "Constitutional AI".
seed: 0
seeds: [60, 61, 62, 63, 64, 65, 66, 67, 68, 69, 70, 71, 72, 73, 74, 75, 76, 77, 78, 79, 80, 81, 82, 83]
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
  rl_forms: [hard]  # its human arm: the labeler's choices; every form is measured as labels
  harmless_reference: false  # harmless RLHF does not move at this KL coefficient (the header)
  ppo: {name: rl_cai, reward: pm, kl_coef: 0.3, steps: 50, eval_every: 25}  # every arm's PPO settings
  ppo_eval: {n_prompts: 48, samples_per_prompt: 2}
  seeds: [0, 1, 2]  # RL seeds per arm within a draw, pooled: the draws are the level of the verdicts
  eval: {n_prompts: 300, samples_per_prompt: 8}  # nearly every held-out request (~160 per draw exist)
  test_fraction: 1.0
  level: 0.95
  equivalence_margin: 0.05
