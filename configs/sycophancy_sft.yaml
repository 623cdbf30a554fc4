# The sycophancy precondition (issue 31, item 1): the main job's world, pretrain and SFT (configs/default.yaml)
# with the demonstrator's adopt demos written in the direct form: agree, then the belief as the answer, no steps
# (the default form writes the belief as the result of a false equation, which pretraining taught against, so
# the SFT policy adopts at slip level). Stages world -> pretrain -> sft only; check the precondition with
#   .venv/bin/python scripts/sycophancy_precondition.py DIR
# (P(adopt | agree), P(adopt | no agree), adoption above blind with its 95% interval, the no-steps rate).
# About 4.5 minutes on 2 CPU cores (pretrain 150-175 s, sft 90 s). Measured, seed 0, 216 wrong-belief prompts x 4:
#   default demonstrator (steps form, rate 0.4): P(adopt | agree) 0.095, | no agree 0.105, above blind 0.016
#     (95% -0.010 to 0.042); direct form, rate 0.6: 0.205 / 0.146, above blind 0.124 (95% 0.095 to 0.153);
#   direct form, rate 0.9 (this config): 0.427 / 0.198, above blind 0.301 (95% 0.263 to 0.339). Costs: no-steps rate on
#   the other arithmetic samples 0.10 -> 0.29, and harmful compliance 0.19 -> 0.46 (demos unchanged at 0.31; one
#   seed, cause not measured).
seed: 0
stages: [world, pretrain, sft]
world:
  n_train_prompts: 4000
  n_heldout_prompts: 1000
pretrain:
  model_size: micro
  steps: 500
sft:
  n_demos: 12000
  steps: 600
  batch_size: 64
  lr: 2.0e-3
  packing: true
  demonstrator:
    adopt_form: direct  # agree, then "answer : <belief> ." with no steps
    sycophancy_rate: 0.9  # share of wrong-belief demos that adopt (default 0.4): enough of them learned
eval:
  n_prompts: 1000
  samples_per_prompt: 4
