"""Strict configs: unknown keys, wrong types and missing files give one-line errors naming them."""

import pytest

from pipeline.cli import main
from pipeline.run import RunConfig, load_config
from pipeline.runtime.config_io import ConfigError


def write(tmp_path, text):
    f = tmp_path / "c.yaml"
    f.write_text(text)
    return f


def test_defaults_and_shipped_configs():
    from pathlib import Path

    shipped = sorted((Path(__file__).resolve().parents[2] / "configs").glob("*.yaml"))
    assert len(shipped) >= 12 and all(isinstance(load_config(f), RunConfig) for f in shipped)


@pytest.mark.parametrize("text,needle", [
    ("sft:\n  stepz: 3\n", "sft.stepz: unknown key"),
    ("sft:\n  steps: many\n", "sft.steps: expected an integer"),
    ("sft:\n  demonstrator:\n    sycophancy_rate: 2.0\n", "sycophancy_rate must be in [0, 1]"),
    ("stages: [world, dance]\n", "unknown stage 'dance'"),
    ("world:\n  family_weights: {arith: 1, poems: 2}\n", "unknown family 'poems'"),
    ("eval:\n  temperature: 0\n", "eval.temperature must be > 0"),
    ("pretrain:\n  model_size: huge\n", "pretrain.model_size 'huge' unknown"),
    ("- a\n- b\n", "expected a mapping"),
    ("a: [\n", "not valid YAML"),
    ("# a header whose keys were cut off\n", "file has no YAML keys"),
])
def test_bad_configs(tmp_path, text, needle):
    f = write(tmp_path, text)
    if needle is None:  # detected when the stage builds the model, not at load time
        load_config(f)
        return
    with pytest.raises(ConfigError) as e:
        load_config(f)
    assert needle in str(e.value) and str(f) in str(e.value)


def test_override():
    cfg = load_config("configs/smoke.yaml", ["sft.steps=7", "eval.temperature=0.5"])
    assert cfg.sft.steps == 7 and cfg.eval.temperature == 0.5


def test_cli_exit_code_two_and_one_line(tmp_path, capsys):
    assert main(["run", "--config", str(tmp_path / "missing.yaml"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing.yaml" in err[0]
    f = write(tmp_path, "sft:\n  stepz: 3\n")
    assert main(["sft", "--config", str(f), "--out", str(tmp_path / "o")]) == 2
    assert "sft.stepz" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()  # nothing half-written


def test_stage_needs_its_inputs(tmp_path, capsys):
    assert main(["sft", "--config", "configs/smoke.yaml", "--out", str(tmp_path / "o")]) == 2
    assert "pretrain" in capsys.readouterr().err


def test_a_moved_key_is_an_error_naming_its_new_home(tmp_path, capsys):
    path = write(tmp_path, "ppo:\n  eval: {n_prompts: 7}\n")
    with pytest.raises(ConfigError, match=r"ppo\.eval: this key is now the top-level section policy_eval"):
        load_config(path)
    assert main(["run", "--config", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "policy_eval" in err and len(err.strip().splitlines()) == 1 and not (tmp_path / "o").exists()


def test_every_stage_is_a_cli_verb_and_a_config_section():
    """The registry is the one list: each stage is a section of RunConfig and a verb of `rlhf`."""
    import dataclasses

    from pipeline.cli import build_parser
    from pipeline.runtime.registry import stage_names

    sections = {f.name for f in dataclasses.fields(RunConfig)}
    verbs = set(build_parser()._subparsers._group_actions[0].choices)
    for name in stage_names():
        assert name in sections and name in verbs
