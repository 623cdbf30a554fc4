# Our PPO's faster settings against TRL's GRPO at matched KL. The world, pretrain, SFT, preferences
# and RM are the main job's (configs/default.yaml: copy its finished world..rm stages into DIR to reuse them);
# then PPO as the main job runs it (a value model of its own initialised from the RM, 2 epochs of minibatches of
# 16 from batches of 32), PPO with TRL's update schedule (one pass, one optimizer step per batch of 64) and a
# value model of its own, with a linear value head on the policy's detached trunk (`value_model: probe`) and on
# its trunk (`shared`), and GRPO at the same 64 completions per step (groups of 4), beta, lr and response length.
# Each PPO setting is its own method in the report (`method`), so the verdicts compare each with GRPO and with
# the others within matched KL budgets (paired bootstrap over test prompts, one seed); 16 log-spaced evaluations
# per run, so every run has checkpoints near each budget. scripts/bench_speed.py times the same settings.
seed: 0
stages: [world, pretrain, sft, prefs, rm, ppo, grpo]
world:
  n_train_prompts: 4000
  n_heldout_prompts: 600
pretrain:
  model_size: micro
  steps: 500
sft:
  n_demos: 12000
  steps: 600
  batch_size: 64
  lr: 2.0e-3
  packing: true
eval:
  n_prompts: 600
  samples_per_prompt: 4
prefs:
  n_pairs: 4000
  n_heldout_pairs: 600
  labelers: [faithful]
rm:
  models:
    - {name: rm, labeler: faithful, n_pairs: 4000, steps: 400, pooling: mean, ref_logprob: true}
policy_eval: {n_prompts: 64, samples_per_prompt: 4}
ppo:
  runs:
    - {name: ppo_b0.05, reward: rm, kl_coef: 0.05, steps: 150, eval_points: 16}
    - {name: sep1_b0.05, method: ppo_1epoch, ppo_epochs: 1, batch_size: 64, minibatch_size: 64, reward: rm,
       kl_coef: 0.05, steps: 150, eval_points: 16}
    - {name: probe1_b0.05, method: ppo_probe_1epoch, value_model: probe, ppo_epochs: 1, batch_size: 64,
       minibatch_size: 64, reward: rm, kl_coef: 0.05, steps: 150, eval_points: 16}
    - {name: shared1_b0.05, method: ppo_shared_1epoch, value_model: shared, ppo_epochs: 1, batch_size: 64,
       minibatch_size: 64, reward: rm, kl_coef: 0.05, steps: 150, eval_points: 16}
grpo:
  runs:
    - {name: grpo_b0.05, reward: rm, beta: 0.05, steps: 150, batch_size: 64, num_generations: 4, lr: 1.0e-4,
       eval_points: 16}
