"""Reward models of several sizes, each from a pretrained LM of its own size: the lm_sizes stage trains the pretrain
recipe at other sizes, an RM names one as ``init: pretrain:<size>``."""

from pathlib import Path

import pytest
import torch
import yaml

from pipeline.runtime.context import RunContext
from pipeline.stages import lm_sizes
from pipeline.stages import rm as rm_stage
from pipeline.stages.rm import Config, RMSpec, init_path, needs


def test_a_sized_init_is_validated_and_resolved(tmp_path):
    with pytest.raises(ValueError, match=r"rm.models\[big\].init 'pretrain:huge': unknown size 'huge'"):
        RMSpec(name="big", init="pretrain:huge")
    assert init_path(tmp_path, "pretrain:small") == tmp_path / "lm_sizes" / "small" / "model"
    assert init_path(tmp_path, "pretrain") == tmp_path / "pretrain" / "model"
    assert init_path(tmp_path, "/some/lm") == Path("/some/lm")
    assert "lm_sizes" in needs(Config(models=(RMSpec(init="pretrain:small"),)))
    assert "lm_sizes" not in needs(Config(models=(RMSpec(init="pretrain"),)))


def test_lm_sizes_config_errors_name_the_field():
    with pytest.raises(ValueError, match="lm_sizes.sizes: unknown size 'giant'"):
        lm_sizes.Config(sizes=("nano", "giant"))
    with pytest.raises(ValueError, match="lm_sizes.sizes: each size at most once"):
        lm_sizes.Config(sizes=("nano", "nano"))


def test_an_rm_of_a_size_the_run_did_not_pretrain_is_an_error_naming_it(tmp_path):
    cfg = Config(models=(RMSpec(name="big", init="pretrain:small"),))
    with pytest.raises(ValueError, match=r"rm.models\[big\].init 'pretrain:small'.*add small to lm_sizes.sizes"):
        rm_stage.run(cfg, RunContext(out=tmp_path), tmp_path / "rm")


def _config(path, **extra):
    cfg = {
        "seed": 0,
        "threads": 1,
        "stages": ["world", "pretrain", "lm_sizes"],
        "world": {"n_train_prompts": 32, "n_heldout_prompts": 8},
        "eval": {"n_prompts": 4, "samples_per_prompt": 1, "max_new_tokens": 4},
        "pretrain": {"model_size": "nano", "steps": 3, "batch_size": 4, "seq_len": 16, "warmup_steps": 1},
        **extra,
    }
    path.write_text(yaml.safe_dump(cfg))
    return path


def test_lm_sizes_trains_the_pretrain_recipe_at_each_size(tmp_path):
    """At the pretrain stage's own size the lm_sizes stage gives the very same weights (same corpus, tokenizer,
    seed, data order and schedule); at another size a model of that shape with the same tokenizer."""
    from pipeline.modeling import SIZES, load_causal_lm, load_tokenizer
    from pipeline.run import load_config, run_stage

    cfg = load_config(_config(tmp_path / "c.yaml", lm_sizes={"sizes": ["nano", "micro"]}))
    out = tmp_path / "run"
    for stage in ("world", "pretrain", "lm_sizes"):
        run_stage(stage, cfg, out)
    base = load_causal_lm(out / "pretrain" / "model").state_dict()
    same = load_causal_lm(lm_sizes.size_dir(out, "nano")).state_dict()
    assert base.keys() == same.keys() and all(torch.equal(base[k], same[k]) for k in base)
    micro = load_causal_lm(lm_sizes.size_dir(out, "micro"))
    assert micro.config.hidden_size == SIZES["micro"].hidden != SIZES["nano"].hidden
    assert (
        load_tokenizer(lm_sizes.size_dir(out, "micro")).get_vocab()
        == load_tokenizer(out / "world" / "tokenizer").get_vocab()
    )
    _, rm_model, _ = rm_stage.init_reward_model(init_path(out, "pretrain:micro"), RMSpec(init="pretrain:micro"))
    assert rm_model.config.hidden_size == SIZES["micro"].hidden


def test_lm_sizes_without_a_size_is_a_no_op_and_from_a_model_path_an_error(tmp_path):
    assert (
        lm_sizes.run(lm_sizes.Config(), RunContext(out=tmp_path, upstream={"pretrain": object()}), tmp_path)["sizes"]
        == {}
    )  # no other size: nothing to pretrain
    from pipeline.stages.pretrain import Config as PretrainConfig

    ctx = RunContext(out=tmp_path, upstream={"pretrain": PretrainConfig(model_path="/some/lm")})
    with pytest.raises(ValueError, match="pretrain.model_path is set"):
        lm_sizes.run(lm_sizes.Config(sizes=("nano",)), ctx, tmp_path / "x")
