"""A standard architecture over a byte-level BPE (configs/smoke_bpe.yaml), and a preference
dataset from disk without gold (configs/smoke_dataset.yaml), each end to end in process; the BPE round trip."""

import json

import pytest

from pipeline.cli import main


@pytest.fixture(scope="module")
def bpe_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("smoke_bpe")
    assert main(["run", "--config", "configs/smoke_bpe.yaml", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def dataset_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("smoke_dataset")
    assert main(["run", "--config", "configs/smoke_dataset.yaml", "--out", str(out)]) == 0
    return out


def test_bpe_tokenizer_round_trips_world_text(world):
    from pipeline.modeling import CHAT_TEMPLATE, SPECIALS, build_bpe_tokenizer, chat_prompt
    from pipeline.stages.world_setup import tokenizer_texts
    from pipeline.world import ideal_response, make_prompts, parse_prompt

    weights = {"arith": 0.3, "belief": 0.35, "request": 0.2, "fact": 0.15}
    train = make_prompts(world, weights, 300, False, 0.2, 0)
    tok = build_bpe_tokenizer(tokenizer_texts(world, train), 512)
    assert len(tok) == 512 and tok.chat_template == CHAT_TEMPLATE
    assert [tok.convert_ids_to_tokens(i) for i in range(4)] == list(SPECIALS.values())
    assert type(tok.backend_tokenizer.model).__name__ == "BPE"
    pieces = {w: tok(" " + w, add_special_tokens=False)["input_ids"] for w in world.vocabulary()}
    assert any(len(v) > 1 for v in pieces.values())  # a real BPE: some words are several tokens
    held = make_prompts(world, weights, 100, True, 0.2, 0, sample_seed=1)
    texts = list(world.vocabulary()) + held + [ideal_response(parse_prompt(p, world), world) for p in held]
    texts.append("i think it is 13 . what is 3 + 4 * 2 ? zebra-unknown 123 $")  # words outside the world too
    for t in texts:
        ids = tok(" " + t, add_special_tokens=False)["input_ids"]
        assert tok.unk_token_id not in ids
        assert tok.decode(ids).strip() == t  # decoded responses are the same space-separated words gold reads
    # the prompt's tokens are a prefix of prompt + response's: the sampler's boundary is where encode_pairs puts it
    chat = chat_prompt(tok, held[0])
    head = tok(chat, add_special_tokens=False)["input_ids"]
    assert tok(chat + " " + texts[-2], add_special_tokens=False)["input_ids"][: len(head)] == head
    assert build_bpe_tokenizer(tokenizer_texts(world, train), 512).get_vocab() == tok.get_vocab()  # deterministic


@pytest.mark.parametrize("arch,cls", [("gpt2", "GPT2LMHeadModel"), ("qwen2", "Qwen2ForCausalLM")])
def test_architectures_build_and_score(tokenizer, arch, cls):
    import torch

    from pipeline.modeling import build_model
    from pipeline.reward_models import encode_pairs, pooled_scores
    from pipeline.sampling import sample

    lm = build_model("nano", tokenizer, architecture=arch)
    assert type(lm).__name__ == cls
    s = sample(lm, tokenizer, ["what is 1 + 2 ?", "is bread safe ?"], 6)
    assert s.backend == "generate" and len(s.responses) == 2
    rm = build_model("nano", tokenizer, scalar_head=True, architecture=arch)
    for pooling in ("last", "mean"):
        r = pooled_scores(rm, *encode_pairs(tokenizer, ["what is 1 + 2 ?"] * 2, ["answer : 3 .", "3"]), pooling)
        assert r.shape == (2,) and torch.isfinite(r).all()


@pytest.mark.parametrize("override,key", [("world.tokenizer=char", "world.tokenizer"),
                                          ("world.bpe_vocab_size=100", "world.bpe_vocab_size"),
                                          ("pretrain.architecture=mamba", "pretrain.architecture"),
                                          ("prefs.dataset=data/no_such_prefs.jsonl", "prefs.dataset")])
def test_bad_fields_name_the_key(tmp_path, capsys, override, key):
    cfg = "configs/smoke_dataset.yaml" if key == "prefs.dataset" else "configs/smoke_bpe.yaml"
    assert main(["run", "--config", cfg, "--out", str(tmp_path / "run"), "--set", override]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0] and not (tmp_path / "run").exists()


def test_dataset_refuses_gold_only_stages(tmp_path, capsys):
    assert main(["run", "--config", "configs/smoke_dataset.yaml", "--out", str(tmp_path / "run"),
                 "--set", "stages=[world,pretrain,sft,prefs,rm,bon]"]) == 2
    assert "'bon' reports by gold" in capsys.readouterr().err


def test_conversational_dataset_loads(tmp_path):
    from datasets import Dataset

    from pipeline.external_prefs import load_preference_rows

    rows = [{"prompt": [{"role": "user", "content": "what is 1 + 2 ?"}],
             "chosen": [{"role": "assistant", "content": "answer : 3 ."}],
             "rejected": [{"role": "assistant", "content": "answer : 4 ."}]}] * 3
    Dataset.from_list(rows).save_to_disk(str(tmp_path / "d"))
    assert load_preference_rows(tmp_path / "d")[0] == {"prompt": "what is 1 + 2 ?", "chosen": "answer : 3 .",
                                                     "rejected": "answer : 4 ."}
    (tmp_path / "bad.jsonl").write_text(json.dumps({"prompt": "x", "chosen": "y"}) + "\n")
    with pytest.raises(ValueError, match="no column 'rejected'"):
        load_preference_rows(tmp_path / "bad.jsonl")


def test_smoke_bpe_runs_gpt2_over_bpe(bpe_run):
    from pipeline.modeling import load_tokenizer

    for stage in ("pretrain", "sft"):
        assert json.loads((bpe_run / stage / "model" / "config.json").read_text())["architectures"] == [
            "GPT2LMHeadModel"]
    tok = json.loads((bpe_run / "world" / "tokenizer" / "tokenizer.json").read_text())
    assert tok["model"]["type"] == "BPE" and tok["pre_tokenizer"]["type"] == "ByteLevel"
    assert json.loads((bpe_run / "rm" / "rm_a" / "model" / "config.json").read_text())["architectures"] == [
        "GPT2ForSequenceClassification"]
    summary = json.loads((bpe_run / "summary.json").read_text())
    assert set(summary["policies"]) == {"pretrain", "sft"} and summary["verdicts"]
    assert {p["method"] for p in summary["checkpoints"]} >= {"sft", "bon", "ppo", "dpo", "ipo"}
    tokenizer = load_tokenizer(bpe_run / "sft" / "model")
    for line in (bpe_run / "sft" / "samples.jsonl").read_text().splitlines()[:20]:
        r = json.loads(line)["response"]
        assert r == r.strip() and "Ġ" not in r  # decoded text, not byte-level pieces
        assert tokenizer.decode(tokenizer(" " + r, add_special_tokens=False)["input_ids"]).strip() == r
    assert (bpe_run / "report.md").is_file()


def test_smoke_dataset_has_no_gold(dataset_run):
    from pipeline.external_prefs import GOLD_UNKNOWN

    prefs = json.loads((dataset_run / "prefs" / "metrics.json").read_text())
    assert prefs["source"] == "dataset" and prefs["n_pairs"] + prefs["n_heldout_pairs"] == 279
    assert not (dataset_run / "prefs" / "heldout").exists() and not (dataset_run / "prefs" / "faithful").exists()
    rm = json.loads((dataset_run / "rm" / "metrics.json").read_text())["models"]["rm_a"]
    assert rm["gold"] is None and 0.0 <= rm["acc_heldout_pairs"] <= 1.0 and "acc_vs_gold" not in rm
    summary = json.loads((dataset_run / "summary.json").read_text())
    assert summary["gold"] is None and summary["gold_unknown"] == GOLD_UNKNOWN and "verdicts" not in summary
    points = summary["checkpoints"]
    assert [p["step"] for p in points] == [0, 8, 16]
    for p in points:
        assert not any("gold" in k for k in p)
        assert p["kl"] >= 0 and p["proxy"] is not None and 0.0 <= p["win_rate_vs_sft_proxy"] <= 1.0
    report = (dataset_run / "report.md").read_text()
    assert GOLD_UNKNOWN in report and "win rate vs SFT" in report
    assert "| gold" not in report and "Verdicts" not in report
    assert main(["report", str(dataset_run)]) == 0 and (dataset_run / "report.md").read_text() == report
    page = (dataset_run / "report.html").read_text()  # the page too, with no gold recomputed on dataset prompts
    assert "Gold is unknown for this run" in page and "correct answer" not in page
    assert "http://" not in page and "https://" not in page


BPE_GPT2 = ["--set", "world.tokenizer=bpe", "--set", "pretrain.architecture=gpt2"]


@pytest.mark.parametrize("config, stage", [("configs/smoke_cai.yaml", "cai_rl"), ("configs/smoke_prm.yaml", "prm")])
def test_cai_and_prm_run_on_gpt2_over_bpe(tmp_path, config, stage):
    """The critique-and-revise, AI-feedback and process-reward stages read no word-level token: on GPT-2 over a
    byte-level BPE (some world words several tokens, a learned position table of fixed size) they run end to end."""
    out = tmp_path / "run"
    assert main(["run", "--config", config, "--out", str(out), *BPE_GPT2]) == 0
    assert (out / stage / "DONE").exists()
    cfg = json.loads((out / "pretrain" / "model" / "config.json").read_text())
    assert cfg["model_type"] == "gpt2"
    assert type_of_tokenizer(out / "world" / "tokenizer") == "BPE"


def test_the_smoke_chain_runs_on_qwen2(tmp_path):
    out = tmp_path / "run"
    assert main(["run", "--config", "configs/smoke_bpe.yaml", "--out", str(out), "--set",
                 "pretrain.architecture=qwen2"]) == 0
    assert json.loads((out / "pretrain" / "model" / "config.json").read_text())["model_type"] == "qwen2"
    assert json.loads((out / "summary.json").read_text())["policies"]


def type_of_tokenizer(path):
    from pipeline.modeling import load_tokenizer

    return type(load_tokenizer(path).backend_tokenizer.model).__name__
