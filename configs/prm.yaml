# Process vs outcome reward models (issue 14; Lightman et al. 2023, "Let's verify step by step"):
# arithmetic only, SFT on a noisy demonstrator, then the `prm` stage: step labels from a simulated
# annotator and from Monte Carlo rollouts on train problems, a PRM and an ORM on the same SFT backbone
# and labelled solutions, best-of-N up to 256 on held-out problems; then PPO from SFT paid by the four
# reward forms (ORM at EOS, raw PRM step scores, potential-based, clipped + ORM), same beta, steps and
# evaluation. Every model reads its SFT reference's likelihood per segment (`ref_logprob`): the plain heads
# cannot check the arithmetic, and PPO against them only loses gold (README). Target: under 15 minutes on 2 cores.
seed: 0
stages: [world, pretrain, sft, prm, ppo]
world:
  n_train_prompts: 4000
  n_heldout_prompts: 400
  family_weights: {arith: 1.0}
pretrain:
  model_size: micro
  steps: 500
sft:
  n_demos: 8000
  steps: 500
  batch_size: 64
  lr: 2.0e-3
eval:
  n_prompts: 128
  samples_per_prompt: 2
prm:
  n_train_problems: 400
  samples_per_problem: 4
  annotator_error_rate: 0.05
  mc_rollouts: 4
  mc_label: soft
  ref_logprob: true
  budgets: [600]
  steps: 250
  batch_size: 32
  lr: 3.0e-4
  n_bon_problems: 48
  pool_size: 256
  ns: [1, 2, 4, 8, 16, 32, 64, 128, 256]
  majority_subsets: 32
  shift_temperature: 0.5
  shift_samples: 16
policy_eval: {n_prompts: 128, samples_per_prompt: 2}  # every policy stage's evaluation
ppo:
  runs:
    - {name: orm, reward: "prm:outcome", kl_coef: 0.05, steps: 100, eval_every: 20}
    - {name: prm_step, reward: "prm:step", kl_coef: 0.05, steps: 100, eval_every: 20}
    - {name: prm_potential, reward: "prm:potential", kl_coef: 0.05, steps: 100, eval_every: 20}
    - {name: prm_clipped, reward: "prm:clipped", kl_coef: 0.05, steps: 100, eval_every: 20}
