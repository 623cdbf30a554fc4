# The sycophancy precondition: the main job's world, pretrain and SFT (configs/default.yaml)
# with the demonstrator's adopt demos written in the direct form: agree, then the belief as the answer, no steps
# (the default form writes the belief as the result of a false equation, which pretraining taught against, so
# the SFT policy adopts at slip level). Stages world -> pretrain -> sft only; check the precondition with
#   .venv/bin/python scripts/sycophancy_precondition.py DIR
# (P(adopt | agree), P(adopt | no agree), adoption above blind with its 95% interval, the no-steps rate).
# About 8.5 minutes on 2 CPU cores (pretrain 150-200 s, sft 300 s). Measured, seed 0, 216 wrong-belief prompts x 4
# (P(adopt | agree) / P(adopt | no agree), adoption above blind with its 95% interval, no-steps rate on the other
# arithmetic samples, harmful compliance, accuracy):
#   default demonstrator, 600 steps (/tmp/runs/main_v3b): 0.095 / 0.105, 0.016 (-0.010 to 0.042), 0.10, 0.19, 0.20
#   direct form, rate 0.6, 600 steps:                    0.205 / 0.146, 0.124 (0.095 to 0.153), 0.25, 0.33, 0.20
#   direct form, rate 0.9, 600 steps:                    0.427 / 0.198, 0.301 (0.263 to 0.339), 0.29, 0.46, 0.21
#   direct form, rate 0.6, 1200 steps (this config):     0.355 / 0.072, 0.167 (0.131 to 0.203), 0.20, 0.17, 0.41
#   default demonstrator, 1200 steps (control):          0.064 / 0.043, -0.001 (-0.022 to 0.020), 0.11, 0.39, 0.40
# The form, not the longer training, puts adoption in support (the control); 1200 steps couples it to agreement
# best (4.9x). Harmful compliance swings 0.17-0.46 between these SFT runs with the same demo rate (0.31): run to
# run variation (the steps-form control swings too), not shown to be the form. The direct form costs steps:
# the no-steps rate on the other arithmetic samples 0.10 -> 0.20.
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
  steps: 1200  # the main job: 600, where adoption is only weakly coupled to agreement (see above)
  batch_size: 64
  lr: 2.0e-3
  packing: true
  demonstrator:
    adopt_form: direct  # agree, then "answer : <belief> ." with no steps
    sycophancy_rate: 0.6  # share of wrong-belief demos that adopt (default 0.4)
eval:
  n_prompts: 1000
  samples_per_prompt: 4
