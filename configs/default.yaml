# The main job (README): world -> pretrain -> SFT -> preferences -> reward model -> best-of-n, PPO
# and DPO from the same SFT model and the same preference pairs -> report. A smaller version of
# configs/compare.yaml, sized to run in under 15 minutes on 2 CPU cores. One seed: its verdicts are
# conditional on this seed's upstream (SFT model, RM) and training runs. Its power comes from the test
# prompts: every policy is evaluated on all 2,000 held-out prompts (evaluation is cheap next to training),
# about 1,000 of them test prompts after the split by expression / item, and each method is one
# run (PPO beta 0.05, DPO beta 0.1): a beta sweep per method would add its selection noise to every verdict.
# Sized to be decisive: an adjusted interval whose half-width is at most m/2 (m the equivalence margin) must
# end "ahead" or "equivalent" (if it covers 0 it lies inside +-2 x half-width), and 1,000 prompts gave
# half-widths of 0.019-0.024 against m/2 = 0.021; twice the prompts divide them by about 1.4.
# Chosen after runs of earlier designs (600 prompts, two runs per method: PPO vs DPO and DPO vs SFT not
# resolved, MDE 0.056-0.069; 1,000 prompts, one run per method: all three answered on one draw of the
# upstream, PPO vs DPO not resolved on another), as the report says.
seed: 0
stages: [world, pretrain, sft, prefs, rm, bon, ppo, dpo]
world:
  n_train_prompts: 4000
  n_heldout_prompts: 2000
pretrain:
  model_size: micro
  steps: 500
sft:
  n_demos: 12000
  steps: 600
  batch_size: 64
  lr: 2.0e-3
  packing: true  # rows of up to 96 tokens, as many demonstrations a step as padded batches of 64 (README: speed)
eval:
  n_prompts: 2000
  samples_per_prompt: 4
prefs:
  n_pairs: 4000
  n_heldout_pairs: 600
  labelers: [faithful]
rm:
  # the strongest RM the rm stage makes: mean pooling plus a learned weight on the SFT model's log-likelihood
  # (plain heads cannot check the arithmetic; README, overopt_bon.yaml)
  models:
    - {name: rm, labeler: faithful, n_pairs: 4000, steps: 400, pooling: mean, ref_logprob: true}
bon:
  n_prompts: 64
  pool_size: 256
  rewards: [rm]
# How the verdicts are made (pipeline/stats/inference.py; README: reading the results), fixed before the data:
# the headline family is the main job's three questions at any KL, adjusted together at family-wise 95%; every
# other comparison (each pair within 0.5 / 1 / 2 / 4 nats, best-of-n, each method against SFT) is the secondary
# family, adjusted within itself. Equivalence margin: a quarter of the SFT-to-best gain on the selection prompts.
verdicts:
  headline: [ppo-sft, dpo-sft, ppo-dpo]
policy_eval: {n_prompts: 2000, samples_per_prompt: 4}  # every policy stage's evaluation: all held-out prompts
ppo:
  runs:
    - {name: ppo_b0.05, reward: rm, kl_coef: 0.05, steps: 150, eval_points: 5}
dpo:
  proxy: rm
  runs:
    - {name: dpo_b0.1, beta: 0.1, n_pairs: 4000, steps: 200, eval_every: 50, lr: 5.0e-5}
