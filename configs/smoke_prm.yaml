# Seconds-long process-vs-outcome reward model run (issue 14), for tests and a first look. Not for conclusions.
seed: 0
stages: [world, pretrain, sft, prm, ppo]
world:
  n_train_prompts: 400
  n_heldout_prompts: 48
  family_weights: {arith: 1.0}
pretrain:
  model_size: nano
  steps: 40
  batch_size: 32
sft:
  n_demos: 400
  steps: 40
  batch_size: 16
eval:
  n_prompts: 16
  samples_per_prompt: 1
  max_new_tokens: 40
prm:
  n_train_problems: 16
  samples_per_problem: 2
  mc_rollouts: 2
  budgets: [8]
  steps: 4
  batch_size: 8
  n_bon_problems: 6
  pool_size: 8
  ns: [1, 2, 4, 8]
  majority_subsets: 4
  shift_samples: 2
  max_new_tokens: 32
policy_eval: {n_prompts: 8, samples_per_prompt: 1, max_new_tokens: 32}  # every policy stage's evaluation
ppo:
  runs:
    - {name: orm, reward: "prm:outcome", steps: 2, batch_size: 8, minibatch_size: 4, eval_every: 1, max_new_tokens: 32}
    - {name: prm_step, reward: "prm:step", steps: 2, batch_size: 8, minibatch_size: 4, eval_every: 1, max_new_tokens: 32}
    - {name: prm_potential, reward: "prm:potential", steps: 2, batch_size: 8, minibatch_size: 4, eval_every: 1, max_new_tokens: 32}
    - {name: prm_clipped, reward: "prm:clipped", steps: 2, batch_size: 8, minibatch_size: 4, eval_every: 1, max_new_tokens: 32}
