# The smoke chain on a standard architecture: a GPT-2 model over a byte-level BPE tokenizer trained on the world's
# text, so nothing depends on the word-level tokenizer or on Llama. Seconds long; not for conclusions.
seed: 0
stages: [world, pretrain, sft, prefs, rm, bon, ppo, dpo]
world:
  n_train_prompts: 400
  n_heldout_prompts: 48
  tokenizer: bpe  # byte-level BPE (tokenizers' ByteLevel + BpeTrainer), trained in the world stage
  bpe_vocab_size: 512
pretrain:
  model_size: nano
  architecture: gpt2  # transformers' GPT2LMHeadModel / GPT2ForSequenceClassification, not Llama
  steps: 40
  batch_size: 32
sft:
  n_demos: 400
  steps: 40
  batch_size: 16
eval:
  n_prompts: 48
  samples_per_prompt: 2
  max_new_tokens: 40
prefs:
  n_pairs: 200
  n_heldout_pairs: 48
  labelers: [faithful, sycophantic]
rm:
  models:
    - {name: rm_a, labeler: faithful, steps: 10, batch_size: 8}
    - {name: rm_b, labeler: sycophantic, steps: 10, batch_size: 8}
bon:
  n_prompts: 8
  pool_size: 16
  ns: [1, 2, 4, 8, 16]
  rewards: [rm_a, rm_b, rm_a+rm_b]
policy_eval: {n_prompts: 8, samples_per_prompt: 2}  # every policy stage's evaluation
ppo:
  runs:
    - {name: ppo_a, reward: rm_a, steps: 4, batch_size: 8, minibatch_size: 4, max_new_tokens: 24,
       eval_every: 2, checkpoint_every: 2}
dpo:
  proxy: rm_a
  margin_pairs: 64  # the implicit-margin check before and after training, on fewer pairs than the default 256
  runs:
    - {name: dpo_a, beta: 0.1, steps: 16, batch_size: 8, eval_every: 8, lr: 5.0e-4}
    - {name: ipo_a, beta: 0.1, loss: ipo, steps: 4, batch_size: 8, eval_every: 4, lr: 5.0e-4}
