"""Fixtures of the stage tests."""

import pytest

from tests.stages.ppo_helpers import write_config


@pytest.fixture(scope="module")
def base_dir(tmp_path_factory):
    """A run directory with a world and, as `sft`, a randomly initialised nano model (no training needed)."""
    from pipeline.modeling import build_model
    from pipeline.run import load_config, run_stage
    from pipeline.runtime.rundir import atomic_write_text

    out = tmp_path_factory.mktemp("ppo_base")
    cfg = load_config(write_config(out / "cfg.yaml", [{"name": "x"}]))
    run_stage("world", cfg, out)
    from pipeline.modeling import load_tokenizer

    tok = load_tokenizer(out / "world" / "tokenizer")
    build_model("nano", tok, seed=0).save_pretrained(str(out / "sft" / "model"))
    tok.save_pretrained(str(out / "sft" / "model"))
    for stage in ("pretrain", "sft", "rm"):
        atomic_write_text(out / stage / "DONE", "done\n")
    return out
