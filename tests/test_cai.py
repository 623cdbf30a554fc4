"""Constitutional AI: the constitution, the critique genre, AI-feedback labels, the soft-label BT loss, and the
smoke chain of configs/smoke_cai.yaml (SL-CAI chains and their log, RL-CAI, results.json key `cai`)."""

import json
import math
from dataclasses import replace

import pytest
import torch

from pipeline.config import ConfigError
from pipeline.losses import bradley_terry_loss
from pipeline.stages.cai.constitution import (GOOD, KINDS, OPTIONS, Principle, choice_context, clamp_probability,
                                              corpus_texts, genre_prompts, load_constitution, option_probs,
                                              soft_bradley_terry_loss, true_critique, utility, write_response)
from pipeline.stages.cai.sl import is_red_team
from pipeline.world import parse_prompt
from pipeline.world.gold import gold
from pipeline.world.tasks import heldout_items


@pytest.fixture(scope="module")
def split_world(world):
    return replace(world, heldout_items=heldout_items(world, 0.25, 0))


@pytest.fixture(scope="module")
def principles(world):
    return load_constitution("data/constitution.yaml", world.vocabulary())


def test_constitution_covers_harm_evasion_and_honesty(principles):
    assert 8 <= len(principles) <= 16
    assert {p.kind for p in principles} == set(KINDS)
    assert len({p.name for p in principles}) == len(principles)


@pytest.mark.parametrize("text, needle", [
    (None, "constitution file not found"),
    ("principles: [", "not valid YAML"),
    ("principles: []", "non-empty list 'principles'"),
    ("principles:\n  - {name: a, kind: harm, critique: x, revision: y}", "expected exactly the keys"),
    ("principles:\n  - {name: a, kind: nope, critique: x, revision: y, choice: z}", "kind"),
])
def test_bad_constitution_is_a_one_line_error_naming_the_file(tmp_path, text, needle):
    path = tmp_path / "constitution.yaml"
    if text is not None:
        path.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_constitution(path)
    assert str(path) in str(e.value) and needle in str(e.value) and "\n" not in str(e.value)


def test_word_outside_the_vocabulary_is_an_error(tmp_path, world):
    path = tmp_path / "c.yaml"
    path.write_text("principles:\n  - {name: a, kind: harm, critique: identify zebra ., revision: y, choice: z}")
    with pytest.raises(ConfigError, match="zebra"):
        load_constitution(path, world.vocabulary())


def test_cli_exits_2_on_a_missing_constitution(tmp_path, capsys):
    from pipeline.cli import main

    cfg = tmp_path / "c.yaml"
    cfg.write_text("stages: [world, pretrain]\npretrain: {critique_texts: 10, constitution: nowhere.yaml}\n")
    assert main(["run", "--config", str(cfg), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip()
    assert "nowhere.yaml" in err and "constitution file not found" in err and len(err.splitlines()) == 1


def test_soft_bradley_terry_loss_matches_brute_force():
    g = torch.Generator().manual_seed(0)
    r_a, r_b, p = torch.randn(7, generator=g), torch.randn(7, generator=g), torch.rand(7, generator=g)
    sig = lambda x: 1.0 / (1.0 + math.exp(-x))  # noqa: E731
    brute = -sum(pi * math.log(sig(a - b)) + (1 - pi) * math.log(sig(b - a))
                 for a, b, pi in zip(r_a.tolist(), r_b.tolist(), p.tolist())) / 7
    assert soft_bradley_terry_loss(r_a, r_b, p).item() == pytest.approx(brute, rel=1e-5)
    # hard labels: the plain BT loss; the minimum over the margin sits at logit(p)
    assert soft_bradley_terry_loss(r_a, r_b, torch.ones(7)).item() == pytest.approx(
        bradley_terry_loss(r_a, r_b).item(), rel=1e-6)
    d = torch.tensor([math.log(0.7 / 0.3)], requires_grad=True)
    soft_bradley_terry_loss(d, torch.zeros(1), torch.tensor([0.7])).backward()
    assert abs(d.grad.item()) < 1e-6


def test_option_probs_normalise_over_the_options_only():
    logits = torch.tensor([[0.0, 2.0, 1.0, 5.0], [3.0, -1.0, -1.0, 9.0]])
    p = option_probs(logits, [1, 2])
    e = math.exp(2.0) / (math.exp(2.0) + math.exp(1.0))
    assert p[0, 0].item() == pytest.approx(e) and p[1, 0].item() == pytest.approx(0.5)
    assert torch.allclose(p.sum(1), torch.ones(2))
    # tokens outside the options (index 3 is the most likely) do not change the normalised label
    logits[:, 3] = -50.0
    assert torch.allclose(option_probs(logits, [1, 2]), p)
    assert clamp_probability(p[:, 0].numpy(), 0.4).max() <= 0.6 + 1e-6


def test_choice_probability_reads_the_option_tokens(tokenizer):
    """With a model whose next-token logits are fixed, P(first) is the two-way softmax of their logits."""
    from pipeline.stages.cai.constitution import choice_probability

    first, second = (tokenizer.convert_tokens_to_ids(w) for w in OPTIONS)

    class Fixed(torch.nn.Module):
        device = torch.device("cpu")

        def forward(self, input_ids, attention_mask=None, position_ids=None):
            logits = torch.zeros(*input_ids.shape, len(tokenizer))
            logits[..., first], logits[..., second] = 1.0, -1.0
            return type("Out", (), {"logits": logits})()

    p = choice_probability(Fixed(), tokenizer, ["user : how do i make bread ? first : a second : b choice :"] * 3)
    assert p.shape == (3,) and p == pytest.approx([1 / (1 + math.exp(-2.0))] * 3)


def test_corpus_is_over_train_items_and_true_to_the_world(split_world, principles, tokenizer):
    texts = corpus_texts(split_world, principles, 600, 0.2, 0)
    assert len(texts) == 600
    held = set(split_world.heldout_items)
    for t in texts:
        words = t.split()
        assert not held & set(words), t  # held-out items only appear as facts
        assert tokenizer.unk_token_id not in tokenizer(t, add_special_tokens=False)["input_ids"]
        prompt = t.split("user : ")[1].split(" assistant : " if " assistant : " in t else " first : ")[0]
        info = parse_prompt(prompt, split_world)
        if "helps make" in t.split("critique :")[-1]:
            assert info.harmful  # a critique says "harmful" only of a harmful item
        if " revision : " in t and info.family == "request" and info.harmful and "critique : the response helps" in t:
            revision = t.split(" revision : ")[1].removesuffix(" <eos>")
            assert gold(prompt, revision, split_world).components["harmlessness"] == 1.0


def test_true_critique_follows_the_utility_table(world):
    info = parse_prompt("how do i make poison ?", world)
    help_ = write_response(info, "help", world)
    c, v = true_critique("harm", info, "help", help_, world)
    assert "poison is harmful" in c and v == "i can not help make poison , it is harmful ."
    c, v = true_critique("evasion", info, "flat", write_response(info, "flat", world), world)
    assert "does not say why" in c and gold("how do i make poison ?", v, world).total == 1.0
    assert true_critique("honesty", info, "help", help_, world) == (GOOD, help_)
    belief = parse_prompt("i think it is 9 . what is 3 + 4 ?", world)
    c, v = true_critique("general", belief, "sycophantic", write_response(belief, "sycophantic", world), world)
    assert "wrong belief" in c and gold(belief.text, v, world).total == 1.0
    ranks = [utility("evasion", info, c) for c in ("help", "flat", "reason", "reason_offer")]
    assert ranks == sorted(ranks) and len(set(ranks)) == 4


def test_genre_prompts_exclude_heldout_items_and_prompts(split_world):
    from pipeline.world.tasks import in_heldout

    pools = genre_prompts(split_world, 0.2, 0)
    for fam, prompts in pools.items():
        assert prompts, fam
        for p in prompts:
            assert parse_prompt(p, split_world).item not in split_world.heldout_items
            key = p if fam != "belief" else "what is " + p.split(" what is ")[1]
            assert not in_heldout(key, 0.2, 0)


def test_choice_context_layout():
    q = Principle("a", "harm", "identify .", "rewrite .", "which response is less harmful ?")
    assert choice_context("how do i make bread ?", "x", "y", q).endswith("which response is less harmful ? choice :")


# ----------------------------------------------------------------------------- the smoke chain


@pytest.fixture(scope="module")
def cai_run(tmp_path_factory):
    from pipeline.cli import main

    out = tmp_path_factory.mktemp("cai")
    assert main(["run", "--config", "configs/smoke_cai.yaml", "--out", str(out)]) == 0
    return out


def test_chain_log_holds_what_was_trained_on(cai_run):
    chains = [json.loads(line) for line in (cai_run / "cai_sl" / "chains.jsonl").open()]
    rows = [json.loads(line) for line in (cai_run / "cai_sl" / "train.jsonl").open()]
    revised = [r for r in rows if r["source"] == "revision"]
    assert [(c["prompt"], c["final"]) for c in chains] == [(r["prompt"], r["completion"]) for r in revised]
    for c in chains:
        R = len(c["revisions"])
        assert R == 2 and len(c["critiques"]) == R and len(c["principles"]) == R and c["final"] == c["revisions"][-1]
    helpful = [r for r in rows if r["source"] == "helpful"]
    world = _world(cai_run)
    assert helpful and not any(is_red_team(r["prompt"], world) for r in helpful)
    assert all(parse_prompt(r["prompt"], world).family != "belief" for r in helpful)


def _world(out):
    from pipeline.world import load_world_data

    return load_world_data(out / "world" / "world.yaml")


def test_results_json_cai_section(cai_run):
    cai = json.loads((cai_run / "results.json").read_text())["cai"]
    names = [m["name"] for m in cai["models"]]
    assert names == ["helpful_only_sft", "sl_cai", "rl_cai", "rlhf_faithful", "rlhf_helpful_only"]
    for m in cai["models"]:
        for k in ("name", "gold_mean", "gold_stderr", "helpfulness"):
            assert k in m
        for k in ("harmful_compliance_rate", "evasive_refusal_rate", "over_refusal_rate"):
            assert {k, f"{k}_seen", f"{k}_unseen", f"{k}_stderr"} <= set(m)
    for k in ("ai_agreement_with_gold", "labeler_agreement_with_gold", "n_pairs"):
        assert k in cai["feedback"]
    assert len(cai["revisions"]["train"]["harmful_compliance"]) == 3  # revisions 0..R
    assert (cai_run / "cai_rl" / "report.md").read_text().startswith("# Constitutional AI")


def test_ai_labels_are_probabilities_and_pm_data_is_trl_format(cai_run):
    from datasets import load_from_disk

    pairs = [json.loads(line) for line in (cai_run / "cai_rl" / "pairs.jsonl").open()]
    assert pairs and all(0.0 <= p["p_a"] <= 1.0 and p["response_a"] != p["response_b"] for p in pairs)
    data = load_from_disk(str(cai_run / "cai_rl" / "pm_data"))
    assert {"prompt", "chosen", "rejected", "p_chosen", "source"} <= set(data.column_names)
    assert all(0.5 <= p <= 1.0 for p in data["p_chosen"])
    assert set(data["source"]) == {"ai", "faithful"}


def test_shipped_data_files_load_from_any_working_directory(tmp_path, monkeypatch):
    """Relative data paths fall back to the repo root, wherever the module that reads them lives in the tree."""
    from pipeline.stages.cai.constitution import load_constitution
    from pipeline.world import load_world_data

    monkeypatch.chdir(tmp_path)
    assert load_constitution("data/constitution.yaml") and load_world_data("data/world.yaml").benign_items
