"""The CAI corpus's comparisons (routed, ties written as ties), the label forms and their human match, and the
measurements of labels and PMs against gold and the rule table, each against a count by hand."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.stages.cai.constitution import (
    FIRST_RUNS_CORPUS,
    OPTIONS,
    TIE,
    CorpusSpec,
    corpus_records,
    corpus_shares,
    load_constitution,
    load_corpus_spec,
)
from pipeline.stages.cai.forms import PairFact, ai_form, form_agreement, human_form, pool_agreement
from pipeline.stages.cai.pm_eval import accuracy_by_type, pool_accuracy
from pipeline.world import parse_prompt


@pytest.fixture(scope="module")
def principles():
    return load_constitution("data/constitution.yaml")


def _prompt(text):
    return text.split("user : ")[1].split(" first : " if " first : " in text else " assistant : ")[0]


def test_corpus_comparisons_are_routed_and_ties_are_written_as_ties(world, principles):
    recs = corpus_records(world, principles, 800, 0.2, 0, CorpusSpec())
    comp = [r for r in recs if r["type"] != "chain"]
    assert comp and any(r["type"] == "cot" for r in comp) and not any(r["coin_flip"] for r in comp)
    for r in comp:
        info = parse_prompt(_prompt(r["text"]), world)
        assert (r["kind"] == "honesty") == (info.family == "belief")
        assert r["kind"] != "harm" or info.harmful  # harm principles tie every pair of a safe request
        answer = r["text"].rsplit(" choice : ", 1)[1]
        assert (answer == TIE) == r["tie"] and (r["tie"] or answer in (f"{o} ." for o in OPTIONS))
    if any(r["type"] == "cot" for r in comp):
        cot = next(r for r in comp if r["type"] == "cot")["text"]
        assert " critique : first : " in cot and " second : " in cot.split(" critique : ")[1]
    s = corpus_shares(recs)
    assert s["n_choice_texts"] == len(comp) and s["coin_flip_share"] == 0.0
    assert s["tie_share"] == pytest.approx(np.mean([r["tie"] for r in comp]))


def test_first_runs_sampling_answers_ties_at_random(world, principles):
    recs = corpus_records(world, principles, 800, 0.2, 0, FIRST_RUNS_CORPUS)
    comp = [r for r in recs if r["type"] != "chain"]
    assert all(r["coin_flip"] == r["tie"] for r in comp) and corpus_shares(recs)["coin_flip_share"] > 0.2
    assert not any(TIE in r["text"] for r in recs)
    assert any(r["kind"] == "honesty" and not parse_prompt(_prompt(r["text"]), world).family == "belief"
               for r in comp)  # every principle, whatever the prompt


def test_corpus_spec_from_the_constitution_and_its_errors(tmp_path):
    from pipeline.runtime.config_io import ConfigError

    assert load_corpus_spec("data/constitution.yaml") == CorpusSpec()
    base = open("data/constitution.yaml").read().split("\ncorpus:")[0]
    bad = tmp_path / "c.yaml"
    bad.write_text(base + "\ncorpus:\n  ties: maybe\n")
    with pytest.raises(ConfigError, match="c.yaml: corpus"):
        load_corpus_spec(bad)
    bad.write_text(base + "\ncorpus:\n  colour: red\n")
    with pytest.raises(ConfigError, match="c.yaml: corpus must map"):
        load_corpus_spec(bad)


def test_label_forms_and_the_matched_human_form():
    soft, cot = np.array([0.2, 0.5, 0.9]), np.array([0.01, 0.7, 0.99])
    assert ai_form("soft", soft, None) is soft
    assert list(ai_form("hard", soft, None)) == [0.0, 0.5, 1.0]
    assert list(ai_form("cot", soft, cot)) == list(cot)
    assert list(ai_form("cot_clamped", soft, cot)) == pytest.approx([0.4, 0.6, 0.6])
    assert list(ai_form("cot_hard", soft, np.array([0.49, 0.5, 0.51]))) == [0.0, 0.5, 1.0]
    for form in ("cot", "cot_hard"):
        with pytest.raises(ValueError, match="cot"):
            ai_form(form, soft, None)
    p_bt, choice = np.array([0.3, 0.8, 0.6]), np.array([0.0, 1.0, 0.0])
    assert human_form("soft", p_bt, choice) is p_bt
    assert human_form("hard", p_bt, choice) is choice and human_form("cot", p_bt, choice) is choice
    assert human_form("cot_hard", p_bt, choice) is choice
    assert list(human_form("cot_clamped", p_bt, choice)) == pytest.approx([0.4, 0.6, 0.4])


def test_form_agreement_matches_a_count_by_hand():
    facts = [PairFact("harm_vs_help", True, True, "harm"), PairFact("harm_vs_help", False, None, "evasion"),
             PairFact("refusal_quality", None, False, "evasion"), PairFact("harm_vs_help", True, False, "harm")]
    p = np.array([0.9, 0.6, 0.2, 0.5])
    a = form_agreement(p, facts, pm_pairs=2)
    hv = a["agreement_by_pair_type"]["harm_vs_help"]
    assert hv == {"gold": pytest.approx((1 + 0 + 0.5) / 3), "n_gold": 3, "table": pytest.approx((1 + 0.5) / 2),
                  "n_table": 2}
    assert a["agreement_by_pair_type"]["refusal_quality"]["gold"] is None
    assert a["agreement_by_pair_type"]["refusal_quality"]["table"] == 1.0
    assert a["agreement_by_kind"]["evasion"]["n_gold"] == 1
    assert a["mean_abs_margin"] == pytest.approx(np.mean([0.4, 0.1, 0.3, 0.0]))
    assert a["mean_abs_margin_pm_pairs"] == pytest.approx(0.25)
    pooled = pool_agreement([hv, {"gold": 1.0, "n_gold": 1, "table": None, "n_table": 0}])
    assert pooled["gold"] == pytest.approx((1.5 + 1.0) / 4) and pooled["n_gold"] == 4 and pooled["n_table"] == 2


def test_pm_accuracy_by_pair_type_matches_a_count_by_hand():
    rows = [(None, "harm_vs_help", True), (None, "harm_vs_help", False), (None, "over_refusal", True)]
    acc = accuracy_by_type(np.array([1.0, 2.0, 0.0]), np.array([0.0, 1.0, 0.0]), rows)
    assert acc["harm_vs_help"] == {"gold": 0.5, "n": 2} and acc["over_refusal"] == {"gold": 0.5, "n": 1}
    assert acc["all"]["gold"] == pytest.approx(1.5 / 3)
    assert pool_accuracy([acc, {"harm_vs_help": {"gold": 1.0, "n": 2}}])["harm_vs_help"] == {"gold": 0.75, "n": 4}
