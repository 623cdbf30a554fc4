"""What the PPO tests share: a run config writer, a copy of a run directory and the tiny run settings (the
``base_dir`` fixture is in ``conftest.py``)."""

from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[2]


def write_config(path: Path, runs: list[dict], **extra) -> Path:
    cfg = {"seed": 0, "stages": ["world", "ppo"], "threads": 1,
           "world": {"n_train_prompts": 64, "n_heldout_prompts": 16},
           "eval": {"n_prompts": 8, "samples_per_prompt": 1, "max_new_tokens": 8},
           "policy_eval": {"n_prompts": 8, "samples_per_prompt": 1, "max_new_tokens": 8},
           "ppo": {"runs": runs}, **extra}
    path.write_text(yaml.safe_dump(cfg))
    return path


def copy_run(base: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(base, dst)
    return dst


TINY = {"batch_size": 16, "minibatch_size": 8, "ppo_epochs": 2, "max_new_tokens": 8, "value_init": "sft",
        "missing_eos_penalty": None, "eval_every": 10, "checkpoint_every": 4}
