"""Config fuzzing: every shipped config, mutated into a bad one in every way a user gets a config wrong, must be
refused by `rlhf run` before anything runs: exit 2, one line naming the file and the key, no traceback, nothing
written to the run directory.

The mutations (seeded): an unknown key in every mapping, a misspelt key, a value of the wrong type for every
leaf, out-of-range numbers, empty lists, a missing or empty data file, YAML cut inside a flow collection, and
stage chains in the wrong order or without a prerequisite.
"""

from __future__ import annotations

import copy
import random
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

from pipeline.cli import main

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = sorted((ROOT / "configs").glob("*.yaml"))
SEED = 20261219
# Numbers where any value means something, so no number is out of range: a penalty (any real), a monitor
# threshold (a signal such as a reward gap is any real).
ANY_NUMBER = {"missing_eos_penalty", "threshold"}
# Lists whose empty value is documented as "the default" (every RM, no budget sweep, one seed, ...).
EMPTY_OK = {"rewards", "budgets", "seeds", "references", "helpful_families", "stop_words", "eval_points",
            "headline", "budget_solutions", "ppo_forms",  # prm: no label-budget curve, no PPO forms
            "lr_grid"}  # prm: no learning-rate search (the configured lr)
# The same, where only the key's place says so (the string keys of its path): a goodhart arm paid by best-of-n only.
# Also no ensemble arms (the monitor alone), no calibration runs beside a frozen threshold, and no calibration draws
# (the monitor judged within each draw only). No other LM sizes: the lm_sizes stage pretrains nothing.
EMPTY_OK_AT = {("goodhart", "arms", "runs"), ("goodhart", "arms"), ("goodhart", "monitor", "calibration"),
               ("goodhart", "monitor", "calibration_draws"), ("lm_sizes", "sizes")}
PROBABILITY_LIKE = ("_rate", "_share", "_fraction")

Path_ = tuple[Any, ...]  # keys (str) and list indices (int) from the top of the YAML data


def walk(node: Any, path: Path_ = ()) -> Iterator[tuple[Path_, Any]]:
    """Every node of the YAML data with its path, parents first."""
    yield path, node
    if isinstance(node, dict):
        for k, v in node.items():
            yield from walk(v, (*path, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from walk(v, (*path, i))


def setting(data: Any, path: Path_, value: Any) -> Any:
    """A deep copy of ``data`` with the node at ``path`` replaced by ``value``."""
    data = copy.deepcopy(data)
    node = data
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    return data


def last_key(path: Path_) -> str:
    return next((p for p in reversed(path) if isinstance(p, str)), "")


def cases(config: Path, rng: random.Random) -> Iterator[tuple[str, Any, list[str]]]:
    """(label, the mutated YAML data or text, words the error line must contain) for every mutation of ``config``."""
    text = config.read_text()
    data = yaml.safe_load(text)
    nodes = list(walk(data))
    dump = lambda d: d  # noqa: E731 - dumped to YAML when the case runs (``run_case``)
    for path, node in nodes:
        if isinstance(node, dict):  # an unknown key in every mapping, and one of its keys misspelt
            yield f"unknown key at {path}", dump(setting(data, (*path, "zzz_unknown"), 1) if path else
                                                {**data, "zzz_unknown": 1}), ["zzz_unknown"]
            if node:
                key = rng.choice(list(node))
                typo = key[:-1] + ("x" if key[-1] != "x" else "y")
                renamed = {(typo if k == key else k): v for k, v in node.items()}
                yield f"misspelt {key!r} at {path}", dump(setting(data, path, renamed) if path else renamed), [typo]
    for path, node in nodes:
        if not path:
            continue
        key = last_key(path)
        wrong = {bool: "maybe", int: "many", float: "many", str: 17, list: 5, dict: [1]}.get(type(node))
        if wrong is not None:
            yield f"wrong type at {path}", dump(setting(data, path, wrong)), [key]
        if isinstance(node, (int, float)) and not isinstance(node, bool) and key not in ANY_NUMBER:
            yield f"negative number at {path}", dump(setting(data, path, -1)), [key]
            if key.endswith(PROBABILITY_LIKE):
                yield f"probability above 1 at {path}", dump(setting(data, path, 1.5)), [key]
        place = tuple(k for k in path if isinstance(k, str))
        if isinstance(node, list) and node and key not in EMPTY_OK and place not in EMPTY_OK_AT:
            yield f"empty list at {path}", dump(setting(data, path, [])), [key]
    for section, key in (("world", "data_file"), ("pretrain", "constitution")):
        chain = data.get("stages", ["world", "pretrain", "sft"])
        if section in chain or (key == "constitution" and {"cai_sl", "cai_rl"} & set(chain)):
            missing = setting(data, (section, key), "data/no_such_file.yaml") if section in data else \
                {**data, section: {key: "data/no_such_file.yaml"}}
            yield f"missing {section}.{key}", dump(missing), [key, "no_such_file.yaml"]
            empty = setting(data, (section, key), "tests/data/empty.yaml") if section in data else \
                {**data, section: {key: "tests/data/empty.yaml"}}
            yield f"empty {section}.{key}", dump(empty), [key, "empty.yaml"]
    opens = [i for i, c in enumerate(text) if c in "[{"]
    for i in rng.sample(opens, min(3, len(opens))):
        yield f"YAML cut at character {i + 1}", text[: i + 1], ["YAML"]
    stages = data.get("stages", [])
    if len(stages) >= 2:
        yield "stages in reverse order", dump({**data, "stages": stages[::-1]}), ["stages", stages[-1]]
        yield "first stage left out", dump({**data, "stages": stages[1:]}), ["stages", stages[0]]


def run_case(tmp: Path, name: str, case: Any, monkeypatch: Any, capsys: Any) -> tuple[int | None, list[str], bool]:
    """(exit code or None if it raised, stderr lines, run directory written) of `rlhf run` on ``case`` (YAML
    text, or data to write as YAML)."""
    import pipeline.draws

    def refuse(*_: Any, **__: Any) -> Any:  # the config got through: the chain would start
        raise AssertionError("accepted")

    monkeypatch.setattr(pipeline.draws, "run", refuse)
    cfg, out = tmp / f"{name}.yaml", tmp / f"{name}-run"
    cfg.write_text(case if isinstance(case, str) else yaml.safe_dump(case, sort_keys=False))
    capsys.readouterr()
    try:
        code: int | None = main(["run", "--config", str(cfg), "--out", str(out)])
    except AssertionError:
        code = -1
    except BaseException:  # noqa: BLE001 - a traceback is what the fuzzer looks for
        code = None
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    return code, err, out.exists()


def all_cases() -> list[tuple[str, str, Any, list[str]]]:
    """(config name, label, YAML data or text, needles) of every mutation of every shipped config, in a seeded order."""
    rng = random.Random(SEED)
    return [(config.name, *case) for config in CONFIGS for case in cases(config, rng)]


def refusal_failures(chosen: list[tuple[str, str, Any, list[str]]], tmp: Path, monkeypatch: Any, capsys: Any
                     ) -> list[str]:
    """What is wrong with how `rlhf run` refuses each case (empty: every case refused cleanly)."""
    failures = []
    for n, (config, label, text, needles) in enumerate(chosen, 1):
        code, err, wrote = run_case(tmp, f"case{n}", text, monkeypatch, capsys)
        problems = {-1: ["accepted"], None: ["raised"]}.get(code, [] if code == 2 else [f"exit {code}"])
        if code != -1 and (len(err) != 1 or not err[0].startswith("rlhf: error: ")):
            problems.append(f"{len(err)} error lines")
        lacking = [w for w in [f"case{n}.yaml", *needles] if err and w not in err[0]]
        if lacking:
            problems.append(f"message lacks {lacking}")
        if wrote:
            problems.append("wrote the run directory")
        if problems:
            failures.append(f"{config}: {label}: {', '.join(problems)}: {err[:1]}")
    return failures


def test_fuzzed_configs_are_refused_cleanly(tmp_path, monkeypatch, capsys):
    """A seeded sample of the mutations, every kind represented (all of them: the slow test below)."""
    every = all_cases()
    by_kind: dict[str, list[Any]] = {}
    for case in every:
        by_kind.setdefault(case[1].split(" at ")[0].split(" ")[0], []).append(case)
    rng = random.Random(SEED)
    chosen = [c for kind in by_kind.values() for c in rng.sample(kind, min(len(kind), 50))]
    failures = refusal_failures(chosen, tmp_path, monkeypatch, capsys)
    print(f"config fuzzing: {len(chosen)} of {len(every)} mutated configs, {len(failures)} failures")
    assert len(by_kind) >= 8 and len(chosen) > 300
    assert not failures, f"{len(failures)} of {len(chosen)} not refused cleanly:\n" + "\n".join(failures[:40])


@pytest.mark.slow
def test_every_fuzzed_config_is_refused_cleanly(tmp_path, monkeypatch, capsys):
    every = all_cases()
    failures = refusal_failures(every, tmp_path, monkeypatch, capsys)
    print(f"config fuzzing: {len(every)} mutated configs, {len(failures)} failures")
    assert not failures, f"{len(failures)} of {len(every)} not refused cleanly:\n" + "\n".join(failures[:200])


@pytest.mark.parametrize("config", CONFIGS, ids=lambda p: p.name)
def test_unmutated_shipped_configs_pass_the_same_checks(config, tmp_path):
    """The fuzzer's starting points are sound: every shipped config loads and its chain is complete."""
    from pipeline.run import check_chain, load_config

    cfg = load_config(config)
    check_chain(cfg, tmp_path / "run", cfg.stages, str(config))
    assert not (tmp_path / "run").exists()
