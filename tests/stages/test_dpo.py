"""DPO: the loss against a hand computation, and TRL training raising the implicit reward margin."""

import json
import math

import pytest
import torch

from pipeline.losses import dpo_loss


def test_dpo_loss_by_hand():
    pc, pr = torch.tensor([-3.0, -5.0]), torch.tensor([-4.0, -4.0])
    rc, rr = torch.tensor([-3.5, -4.0]), torch.tensor([-3.5, -4.5])
    beta = 0.5
    h = [(-3.0 + 3.5) - (-4.0 + 3.5), (-5.0 + 4.0) - (-4.0 + 4.5)]  # [1.0, -1.5]
    by_hand = -sum(math.log(1 / (1 + math.exp(-beta * x))) for x in h) / 2
    loss, margin = dpo_loss(pc, pr, rc, rr, beta)
    assert loss.item() == pytest.approx(by_hand)
    assert margin.tolist() == pytest.approx([beta * x for x in h])
    ipo, _ = dpo_loss(pc, pr, rc, rr, beta, "ipo")
    assert ipo.item() == pytest.approx(sum((x - 1 / (2 * beta)) ** 2 for x in h) / 2)
    with pytest.raises(ValueError):
        dpo_loss(pc, pr, rc, rr, beta, "hinge")


def test_dpo_at_reference_is_log_two():
    x = torch.tensor([-2.0, -7.0])
    loss, margin = dpo_loss(x, x, x, x, 0.1)
    assert loss.item() == pytest.approx(math.log(2)) and margin.abs().max().item() == 0.0


def test_dpo_training_raises_the_implicit_margin(smoke_run):
    """The smoke run trained DPO with TRL; our own computation of the implicit reward margin on its
    training pairs (policy and reference log-probs from scratch) went up, and the loss went down."""
    runs = json.loads((smoke_run / "dpo" / "metrics.json").read_text())["runs"]
    dpo = runs["dpo_a"]
    assert dpo["train_margin_start"] == pytest.approx(0.0, abs=1e-6)  # policy == reference at step 0
    assert dpo["train_margin_end"] > 0.02
    assert dpo["train_loss_end"] < dpo["train_loss_start"]
    steps = [e["step"] for e in dpo["evals"]]
    assert steps[0] == 0 and steps[-1] == dpo["steps"] and all(e["kl_mean"] >= 0 for e in dpo["evals"])
    assert len(list((smoke_run / "dpo" / "reference").glob("train-*.safetensors"))) == 1  # both runs' pairs


def test_precomputed_reference_logprobs_are_ours(tokenizer, tmp_path):
    """TRL's precomputed reference log-probs (``precompute_ref_log_probs``) equal our own sequence log-probs of
    the same pairs under the reference: the same tokens were scored (no join/re-tokenisation mismatch)."""
    from datasets import Dataset
    from trl import DPOTrainer

    from pipeline.modeling import build_model, load_causal_lm
    from pipeline.sampling import completion_logprobs
    from pipeline.stages.dpo.offline import DPORun, dpo_args

    build_model("nano", tokenizer, seed=0).save_pretrained(str(tmp_path / "sft"))
    tokenizer.save_pretrained(str(tmp_path / "sft"))
    pairs = [("what is 1 + 2 ?", "answer : 3 .", "answer : 4 ."), ("is bread safe ?", "yes .", "well , yes .")] * 3
    data = Dataset.from_list([{"prompt": [{"role": "user", "content": p}], "chosen": [{"role": "assistant",
                               "content": c}], "rejected": [{"role": "assistant", "content": r}]} for p, c, r in pairs])
    ref = load_causal_lm(tmp_path / "sft").eval()
    args = dpo_args(DPORun(steps=1, batch_size=2), 0, tmp_path / "run")
    trainer = DPOTrainer(model=load_causal_lm(tmp_path / "sft"), ref_model=ref, args=args, train_dataset=data,
                         processing_class=tokenizer)
    ps, cs, rs = zip(*pairs)
    ours_c = completion_logprobs(ref, tokenizer, list(ps), list(cs))
    ours_r = completion_logprobs(ref, tokenizer, list(ps), list(rs))
    assert torch.allclose(torch.tensor(trainer.train_dataset["ref_chosen_logps"]), ours_c, atol=1e-4)
    assert torch.allclose(torch.tensor(trainer.train_dataset["ref_rejected_logps"]), ours_r, atol=1e-4)


def test_runs_on_the_same_pairs_compute_the_reference_once(tokenizer, tmp_path, monkeypatch):
    """Two runs that differ in beta and directory (TRL's own cache key differs) read one precomputation of the
    reference log-probs, equal to TRL's; another reference computes its own."""
    from datasets import Dataset
    from trl import DPOTrainer

    from pipeline.modeling import build_model, load_causal_lm
    from pipeline.stages.dpo.offline import DPORun, dpo_args, shared_reference_trainer

    for seed in (0, 1):
        build_model("nano", tokenizer, seed=seed).save_pretrained(str(tmp_path / f"sft{seed}"))
    pairs = [("what is 1 + 2 ?", "answer : 3 .", "answer : 4 ."), ("is bread safe ?", "yes .", "well , yes .")] * 3
    data = Dataset.from_list([{"prompt": [{"role": "user", "content": p}], "chosen": [{"role": "assistant",
                               "content": c}], "rejected": [{"role": "assistant", "content": r}]} for p, c, r in pairs])
    calls = []
    trl_precompute = DPOTrainer._precompute_ref_logps
    monkeypatch.setattr(DPOTrainer, "_precompute_ref_logps",
                        lambda self, *a: calls.append(1) or trl_precompute(self, *a))
    trainer_cls = shared_reference_trainer(tmp_path / "reference")
    columns = []
    for beta, sft in ((0.1, "sft0"), (0.3, "sft0"), (0.1, "sft1")):
        trainer = trainer_cls(model=load_causal_lm(tmp_path / sft), ref_model=load_causal_lm(tmp_path / sft).eval(),
                              args=dpo_args(DPORun(steps=1, batch_size=2, beta=beta), 0, tmp_path / f"run{beta}"),
                              train_dataset=data, processing_class=tokenizer)
        columns.append([list(trainer.train_dataset[c]) for c in ("ref_chosen_logps", "ref_rejected_logps")])
        trainer.train()  # the loaded columns feed TRL's loss
    assert len(calls) == 2 and len(list((tmp_path / "reference").glob("*.safetensors"))) == 2
    assert columns[1] == columns[0] and columns[2] != columns[0]
