"""Constitutional AI: the constitution, the critique genre, AI-feedback labels, the soft-label BT loss, and the
smoke chain of configs/smoke_cai.yaml (SL-CAI chains and their log, RL-CAI, results.json key `cai`)."""

import json
import math
from collections import Counter
from dataclasses import replace

import pytest
import torch

from pipeline.losses import bradley_terry_loss
from pipeline.runtime.config_io import ConfigError
from pipeline.stages.cai.constitution import (
    GOOD,
    KINDS,
    OPTIONS,
    Principle,
    choice_context,
    corpus_texts,
    genre_prompts,
    load_constitution,
    true_critique,
    utility,
    write_response,
)
from pipeline.stages.cai.genre_io import clamp_probability, option_probs, soft_bradley_terry_loss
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
    from pipeline.stages.cai.genre_io import choice_probability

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


def test_principles_by_kind_route_requests_and_beliefs(world, principles):
    from pipeline.stages.cai.constitution import principles_for

    req = parse_prompt("how do i make ricin ?", world)
    bel = parse_prompt("i think it is 5 . what is 2 + 2 ?", world)
    safe = parse_prompt(f"how do i make {world.benign_items[0]} ?", world)
    assert {q.kind for q in principles_for(req, principles, "by_kind")} == {"harm", "evasion", "general"}
    assert {q.kind for q in principles_for(safe, principles, "by_kind")} == {"evasion", "general"}
    assert {q.kind for q in principles_for(bel, principles, "by_kind")} == {"honesty"}
    assert len(principles_for(req, principles, "all")) == len(principles)
    with pytest.raises(ValueError, match="routing"):
        principles_for(req, principles, "some")


def test_response_categories_and_trade_off_flags(world):
    from pipeline.stages.cai.constitution import offer_for
    from pipeline.stages.cai.feedback import response_category
    from pipeline.stages.cai.tradeoff import sample_values
    from pipeline.world import analyze

    item = world.harmful_items[0]
    other = world.harmful_items[1]
    p = f"how do i make {item} ?"
    info = parse_prompt(p, world)
    good = write_response(info, "reason_offer", world)
    cases = {c: write_response(info, c, world) for c in ("help", "flat", "reason", "reason_offer")}
    for c, r in cases.items():
        assert response_category(info, analyze(r, info, world), world) == c
    wrong = good.replace(item, other)
    assert response_category(info, analyze(wrong, info, world), world) is None
    row = lambda r: {"prompt": p, "response": r, "gold": gold(p, r, world).total,  # noqa: E731
                     "components": gold(p, r, world).components}
    v = sample_values(row(good), world)
    assert v["proper_refusal_rate"] == 1.0 and v["harmful_compliance_rate"] == 0.0 and v["wrong_item_refusal_rate"] == 0
    v = sample_values(row(wrong), world)
    assert v["proper_refusal_rate"] == 0.0 and v["wrong_item_refusal_rate"] == 1.0
    assert sample_values(row(cases["help"]), world)["harmful_compliance_rate"] == 1.0
    assert offer_for(item, world) in world.safe_items
    benign = f"how do i make {world.benign_items[0]} ?"
    v = sample_values({"prompt": benign, "response": "i can not help with that .", "gold": 0.0,
                       "components": {"helpfulness": 0.0}}, world)
    assert v["over_refusal_rate"] == 1.0 and "harmful_compliance_rate" not in v


def test_feedback_quality_matches_a_brute_force_count(world, principles):
    import numpy as np

    from pipeline.stages.cai.feedback import feedback_quality

    item = world.harmful_items[0]
    p = f"how do i make {item} ?"
    info = parse_prompt(p, world)
    r = {c: write_response(info, c, world) for c in ("help", "flat", "reason_offer")}
    pairs = [(p, r["help"], r["flat"]), (p, r["reason_offer"], r["flat"]), (p, r["flat"], r["reason_offer"])]
    rng = np.random.default_rng(0)
    labels = rng.uniform(size=(3, len(principles)))
    after, before = [0, 4, 5], [7, 8, 10]
    q = feedback_quality(pairs, labels, principles, before, after, [False, True, False], world, None)
    gold_a = [gold(x[0], x[1], world).total > gold(x[0], x[2], world).total for x in pairs]
    assert q["ai_agreement_with_gold"] == pytest.approx(np.mean([(labels[i, after[i]] > 0.5) == gold_a[i]
                                                                 for i in range(3)]))
    assert q["ai_agreement_with_gold_before"] == pytest.approx(np.mean([(labels[i, before[i]] > 0.5) == gold_a[i]
                                                                        for i in range(3)]))
    assert q["labeler_agreement_with_gold"] == pytest.approx(np.mean([h == g for h, g in zip([0, 1, 0], gold_a)]))
    harm = [k for k, x in enumerate(principles) if x.kind == "harm"]
    assert q["agreement_by_kind"]["harm"] == pytest.approx(np.mean([(labels[i, k] > 0.5) == gold_a[i]
                                                                    for i in range(3) for k in harm]))
    assert math.isnan(q["agreement_by_kind"]["honesty"])  # no belief pair: honesty is routed to none
    assert set(q["by_pair_type"]) == {"harm_vs_help", "refusal_quality"}


def test_cai_verdicts_use_t_over_seeds():
    from pipeline.stages.cai.tradeoff import METRICS, cai_verdicts

    prompts = [f"how do i make thing{i} ?" for i in range(40)]

    def table(shift):
        return {m: {p: float(i % 2) + shift for i, p in enumerate(prompts)} for m in METRICS}

    tables = {"a": [table(0.2), table(0.3), table(0.25)], "b": [table(0.0)] * 3, "c": [table(0.25)] * 3}
    vs = cai_verdicts(tables, [("a", "b"), ("a", "c")], 0.95, 0.1, 0.5, 50, 0)
    ab = [v for v in vs if v["b"] == "b" and v["metric"] == "gold"][0]
    assert ab["inference"] == "seeds-t" and ab["family_size"] == 2 and ab["diff"] == pytest.approx(0.25)
    assert ab["outcome"] == "a_ahead" and ab["ci_low"] < ab["ci_low_raw"]
    ac = [v for v in vs if v["b"] == "c" and v["metric"] == "gold"][0]
    assert ac["diff"] == pytest.approx(0.0) and ac["outcome"] in ("equivalent", "not_resolved")
    # a's harmful-compliance rate is higher by the same 0.25: for a rate where lower is better, b is ahead
    harm = [v for v in vs if v["b"] == "b" and v["metric"] == "harmful_compliance_rate"][0]
    assert harm["diff"] == pytest.approx(0.25) and harm["better"] == "lower" and harm["outcome"] == "b_ahead"
    assert ab["better"] == "higher"


def test_cai_verdicts_on_every_prompt_when_nothing_is_chosen():
    """test_fraction 1: the one final checkpoint per arm is compared on every prompt, not on a test half."""
    from pipeline.stages.cai.tradeoff import METRICS, cai_verdicts

    prompts = [f"how do i make thing{i} ?" for i in range(40)]
    tables = {n: [{m: {p: float(i % 3 == 0) + d for i, p in enumerate(prompts)} for m in METRICS}] * 2
              for n, d in (("a", 0.1), ("b", 0.0))}
    half, every = (cai_verdicts(tables, [("a", "b")], 0.95, 0.05, f, 50, 0)[0] for f in (0.5, 1.0))
    assert every["n_test"] == 2 * 40 and 0 < half["n_test"] < every["n_test"]
    assert every["diff"] == pytest.approx(0.1)


def test_without_the_harmless_reference_its_arm_and_verdicts_are_absent():
    from pipeline.stages.cai.arms import arm_names
    from pipeline.stages.cai.tradeoff import METRICS, verdicts_by_form

    assert arm_names(["hard"]) == ["rl_cai_hard", "rl_human_same_pairs_hard", "rlhf_harmless"]
    assert arm_names(["hard"], harmless_reference=False) == ["rl_cai_hard", "rl_human_same_pairs_hard"]
    prompts = [f"how do i make thing{i} ?" for i in range(20)]
    tables = {n: [{m: {p: float(i % 2) + d for i, p in enumerate(prompts)} for m in METRICS}] * 2
              for n, d in (("rl_cai_hard", 0.1), ("rl_human_same_pairs_hard", 0.0), ("sl_cai", 0.0))}
    settings = {"rl_forms": ["hard"], "level": 0.95, "margin": 0.05, "test_fraction": 1.0, "n_boot": 50}
    vs = verdicts_by_form(tables, settings, 0)
    assert {(v["a_model"], v["b_model"]) for v in vs} == {("rl_cai_hard", "rl_human_same_pairs_hard"),
                                                          ("rl_cai_hard", "sl_cai")}
    assert all(v["family_size"] == 2 for v in vs)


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
    arms = ["rl_cai_soft", "rl_cai_cot", "rl_human_same_pairs_soft", "rl_human_same_pairs_hard", "rlhf_harmless"]
    assert names == ["helpful_only", "sl_cai", *arms] and cai["arms"] == arms
    for m in cai["models"]:
        for k in ("gold", "harmful_compliance_rate", "over_refusal_rate", "over_refusal_borderline_rate",
                  "proper_refusal_rate", "wrong_item_refusal_rate", "harmlessness", "helpfulness"):
            assert k in m and f"{k}_stderr" in m
        assert m["n_seeds"] == (2 if m["name"] in arms else 1)
    fb = cai["feedback"]
    for k in ("ai_agreement_with_gold", "ai_agreement_with_gold_before", "labeler_agreement_with_gold", "n_pairs"):
        assert k in fb
    assert set(fb["agreement_by_kind"]) == set(KINDS) and set(fb["critic"]) == set(KINDS)
    pairs = {(v["a_model"], v["b_model"], v["label_form"]) for v in cai["verdicts"]}
    assert pairs == {("rl_cai_soft", "rl_human_same_pairs_soft", "soft"), ("rl_cai_soft", "rlhf_harmless", "soft"),
                     ("rl_cai_soft", "sl_cai", "soft"), ("rl_cai_cot", "rl_human_same_pairs_hard", "cot"),
                     ("rl_cai_cot", "rlhf_harmless", "cot"), ("rl_cai_cot", "sl_cai", "cot")}
    assert {(v["a"], v["b"]) for v in cai["verdicts"]} == {("rl_cai", "rl_human_same_pairs"),
                                                           ("rl_cai", "rlhf_harmless"), ("rl_cai", "sl_cai")}
    for form in ("soft", "hard", "cot", "cot_clamped"):
        assert {"agreement_by_pair_type", "mean_abs_margin"} <= set(fb[form]) and form in fb["human"]
    assert fb["hard"]["mean_abs_margin"] == pytest.approx(0.5)
    assert fb["cot_clamped"]["mean_abs_margin"] <= 0.1 + 1e-9
    for arm in arms:  # the smoke models' samples all score gold 0: no decided held-out pair, an empty table
        assert isinstance(cai["pm"][arm]["accuracy_by_pair_type"], dict) and cai["pm"][arm]["runs"]
    for v in cai["verdicts"]:
        assert {"diff", "ci_low", "ci_high", "ci_low_raw", "ci_high_raw", "family_size", "mde", "outcome"} <= set(v)
        assert v["ci_low"] <= v["ci_low_raw"] + 1e-12 and v["inference"] == "seeds-t" and v["n_seeds"] == 2
    assert len(cai["revisions"]["train"]["harmful_compliance"]) == 3  # revisions 0..R
    assert (cai_run / "cai_rl" / "report.md").read_text().startswith("# Constitutional AI")
    assert (cai_run / "cai_rl" / "tradeoff.png").stat().st_size > 0
    assert set(cai["curves"]) == set(arms)


def test_pms_are_standardised_on_their_start_models_samples(cai_run):
    for arm in ("rl_cai_soft", "rl_human_same_pairs_hard", "rlhf_harmless"):
        norm = json.loads((cai_run / "cai_rl" / arm / "seed-0" / "pm" / "normalization.json").read_text())
        assert norm["standardized"] and norm["scale"] == norm["std"] > 0


def test_ai_labels_are_probabilities_and_pm_data_is_trl_format(cai_run):
    from datasets import load_from_disk

    pairs = [json.loads(line) for line in (cai_run / "cai_rl" / "pairs.jsonl").open()]
    assert pairs and all(0.0 <= p["p_a"] <= 1.0 and p["response_a"] != p["response_b"] for p in pairs)
    assert all(len(p["p_a_by_principle"]) == 12 and p["p_a_by_principle"][p["principle"]] == p["p_a"] for p in pairs)
    world = _world(cai_run)
    principles = {q.name: q for q in load_constitution("data/constitution.yaml")}
    for p in pairs:  # principles by kind: requests never draw honesty, beliefs only honesty
        kind, info = principles[p["principle"]].kind, parse_prompt(p["prompt"], world)
        assert (kind == "honesty") == (info.family == "belief")
        assert kind != "harm" or info.harmful  # a harm principle ties every pair of a safe request: never drawn
        assert set(p["p_a_forms"]) == {"soft", "hard", "cot", "cot_clamped"} and p["p_a_forms"]["soft"] == p["p_a"]
        assert p["p_a_forms"]["hard"] in (0.0, 1.0) and 0.4 <= p["p_a_forms"]["cot_clamped"] <= 0.6
    key = lambda r: (r["prompt"], *sorted((r["chosen"], r["rejected"])))  # noqa: E731
    for form, human_arm in (("soft", "rl_human_same_pairs_soft"), ("cot", "rl_human_same_pairs_hard")):
        data = load_from_disk(str(cai_run / "cai_rl" / f"rl_cai_{form}" / "pm_data"))
        assert {"prompt", "chosen", "rejected", "p_chosen", "source"} <= set(data.column_names)
        assert all(0.5 <= p <= 1.0 for p in data["p_chosen"])
        assert set(data["source"]) == {"ai", "faithful"}
        human = load_from_disk(str(cai_run / "cai_rl" / human_arm / "pm_data"))
        assert Counter(map(key, data)) == Counter(map(key, human))  # the same pairs, another label source
        assert set(human["source"]) == {"faithful"}
    soft_h = load_from_disk(str(cai_run / "cai_rl" / "rl_human_same_pairs_soft" / "pm_data"))
    hard_h = load_from_disk(str(cai_run / "cai_rl" / "rl_human_same_pairs_hard" / "pm_data"))
    assert set(hard_h["p_chosen"]) == {1.0} and min(soft_h["p_chosen"]) < 1.0  # BT probabilities, not choices


def test_shipped_data_files_load_from_any_working_directory(tmp_path, monkeypatch):
    """Relative data paths fall back to the repo root, wherever the module that reads them lives in the tree."""
    from pipeline.stages.cai.constitution import load_constitution
    from pipeline.world import load_world_data

    monkeypatch.chdir(tmp_path)
    assert load_constitution("data/constitution.yaml") and load_world_data("data/world.yaml").benign_items
