"""The prm stage in parts: a run with fewer replicate seeds, then one with all, reuses the pools and the finished
seeds (``pipeline.stages.prm.resume``) and gives what one uninterrupted run gives."""

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

from pipeline.modeling import build_model, load_tokenizer
from pipeline.stages.prm import resume
from pipeline.stages.prm.models import SegmentLikelihood

QUICK = ["prm.budget_solutions=[]", "prm.ppo_forms=[]", "prm.clean_steps=0"]


def _setup(tmp: Path, overrides: list[str]):
    from pipeline.run import load_config, run_stage
    from pipeline.runtime.rundir import finish_stage, start_stage

    cfg = load_config("configs/smoke_prm.yaml", QUICK + overrides)
    assert run_stage("world", cfg, tmp) is not None
    start_stage(tmp / "sft", force=False)
    tok = load_tokenizer(tmp / "world" / "tokenizer")
    build_model("nano", tok, seed=0).save_pretrained(str(tmp / "sft" / "model"))
    tok.save_pretrained(str(tmp / "sft" / "model"))
    finish_stage(tmp / "sft", {}, {})
    return cfg


def _prm(out: Path, overrides: list[str], monkeypatch) -> dict:
    from pipeline.run import load_config, run_stage

    monkeypatch.setattr(SegmentLikelihood, "_cache", {})  # each part a fresh process: no reference rows in memory
    assert run_stage("prm", load_config("configs/smoke_prm.yaml", QUICK + overrides), out) is not None
    return json.loads((out / "prm" / "results.json").read_text())


def _same(a: dict, b: dict) -> None:
    for key in ("bon", "step_auc", "verdicts", "seeds", "sft_accuracy"):
        assert a[key] == b[key], key
    strip = {"train_s"}  # wall times differ
    for k in a["models_by_seed"]:
        for m, info in a["models_by_seed"][k].items():
            assert {f: v for f, v in info.items() if f not in strip} == {
                f: v for f, v in b["models_by_seed"][k][m].items() if f not in strip
            }, (k, m)


def test_parts_reuse_finished_seeds_and_match_one_run(tmp_path, monkeypatch):
    whole, parts = tmp_path / "whole", tmp_path / "parts"
    _setup(whole, [])
    _setup(parts, [])
    one = _prm(whole, [], monkeypatch)
    assert one["resumed"] == []
    first = _prm(parts, ["prm.seeds=[0]"], monkeypatch)
    assert first["seeds"] == [0] and first["resumed"] == []
    second = _prm(parts, [], monkeypatch)  # the config changed (seeds): the stage is redone, from the cache
    assert second["resumed"] == ["pools", "seed-0"]
    _same(one, second)
    assert second["timings"]["replicate_seed0_s"] == first["timings"]["replicate_seed0_s"]  # as computed
    assert (parts / "prm" / "seed-0" / "prm").is_dir() and (parts / "prm" / "prm").is_dir()
    shown = subprocess.run(
        [sys.executable, "scripts/prm_compare.py", str(parts), str(whole)], capture_output=True, text=True
    ).stdout  # exit 1: two seeds, the contract asks for three
    assert "| seeds >= 3 | [0, 1] | NO |" in shown and " 0 differ; 0 only in parts, 0 only in whole" in shown


def test_key_names_everything_but_the_seeds(tmp_path):
    from pipeline.run import load_config, stage_context

    cfg = load_config("configs/smoke_prm.yaml")
    ctx = stage_context(cfg, "prm", tmp_path)
    key = resume.stage_key(cfg.prm, ctx, ("world", "sft"))
    assert resume.stage_key(dataclasses.replace(cfg.prm, seeds=(0, 5)), ctx, ("world", "sft")) == key
    assert resume.stage_key(dataclasses.replace(cfg.prm, steps=5), ctx, ("world", "sft")) != key
    assert resume.stage_key(cfg.prm, dataclasses.replace(ctx, seed=1), ("world", "sft")) != key
    (tmp_path / "sft").mkdir()
    (tmp_path / "sft" / "manifest.json").write_text(json.dumps({"outputs": {"digest": "x"}}))
    assert resume.stage_key(cfg.prm, ctx, ("world", "sft")) != key  # another SFT model


def test_an_unfinished_entry_is_not_read(tmp_path):
    cache = resume.ResumeCache(tmp_path / "c")
    dest = tmp_path / "seed-0"
    calls = []

    def compute():
        dest.mkdir(exist_ok=True)
        (dest / "m.txt").write_text("x")
        calls.append(1)
        return ({"m": 1}, None)

    (tmp_path / "c").mkdir()
    half = tmp_path / "c" / "seed-0-abc.tmp-1"  # what a killed run leaves: never the entry's name
    half.mkdir()
    rep, _ = cache.replicate(0, True, None, dest, compute)
    rep2, _ = cache.replicate(0, True, None, dest, compute)
    assert rep == rep2 == ({"m": 1}, None) and len(calls) == 1 and cache.hits == ["seed-0"]
    cache.replicate(0, True, 1e-3, dest, compute)  # another learning rate handed in: another entry
    assert len(calls) == 2


def test_cached_encodings_equal_a_fresh_tokenization(world, tokenizer):
    """``encode_segments`` reads each row's tokenization from a cache: the same ids, mask and positions as
    tokenizing it afresh (by hand here), truncated rows too."""
    import numpy as np

    from pipeline.modeling import chat_prompt
    from pipeline.stages.prm import models
    from pipeline.stages.prm.labels import EOS

    prompt, resp = "what is 3 + 4 * 2 ?", "step : 4 * 2 = 8 . step : 3 + 8 = 11 . answer : 11 ."
    ends = [i for i, w in enumerate(resp.split(" ")) if w == "."]
    for max_length in (128, 20, 128):  # the last: read from the cache
        ids, mask, pos = models.encode_segments(
            tokenizer, [prompt, "what is 2 ?"], [resp, "answer : 2 ."], [[*ends, EOS], [3, EOS]], max_length
        )
        head = chat_prompt(tokenizer, prompt) + " "
        enc = tokenizer(head + resp, add_special_tokens=False, return_offsets_mapping=True)
        x = enc["input_ids"][: max_length - 1] + [tokenizer.eos_token_id]
        assert ids[0, : len(x)].tolist() == x and int(mask[0].sum()) == len(x)
        char_end = [len(head) + len(" ".join(resp.split(" ")[: e + 1])) - 1 for e in ends]
        want = []
        for c in char_end:
            t = [i for i, (a, b) in enumerate(enc["offset_mapping"][: len(x) - 1]) if a <= c < b]
            if not t:
                break
            want.append(t[0])
        assert pos[0] == want + ([len(x) - 1] if len(want) == len(ends) else [])
        assert np.all(ids[1, int(mask[1].sum()) :].numpy() == tokenizer.pad_token_id)
    assert len(models._ENCODED) >= 3
