"""The rlhf mdp CLI demos write their PNG/JSON and reject bad input."""

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.mdp import demos as cli

ROOT = Path(__file__).resolve().parents[2]
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def all_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("mdp_all")
    parser = argparse.ArgumentParser(prog="rlhf mdp")
    cli.add_subparsers(parser)
    rc = cli.main(parser.parse_args(["all", "--out", str(out)]))
    return rc, out


def test_all_demos_write_json_and_png(all_out):
    rc, out = all_out
    assert rc == 0
    for name in cli.DEMOS:
        assert (out / f"{name}.png").read_bytes()[:8] == PNG
        json.loads((out / f"{name}.json").read_text())
    res = json.loads((out / "results.json").read_text())
    assert set(res) == set(cli.DEMOS)
    assert res["offswitch"]["uniform_-40_60"]["analytic"] == 8.0
    assert res["shaping"]["grzes"]["threshold"] == 10 / 99
    assert res["irl"]["lp_irl"]["expert_optimal"]
    assert res["ird"]["target_reach"]["ird_per_state"] >= 0.0
    assert res["ird"]["maxent_likelihood"]["posterior_std"]["dirt"] > 0.4  # ~ the prior's 0.58
    assert res["ird"]["posterior_std"]["dirt"] < 0.4
    assert res["ird"]["lava_share_literal"] > res["ird"]["lava_share_ird"]
    assert res["irl"]["mce"]["occupancy_gap"] < res["irl"]["uniform_occupancy_gap"]
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temp files left


def test_subparsers_parse_each_demo():
    parser = argparse.ArgumentParser(prog="rlhf mdp")
    cli.add_subparsers(parser)
    for name in [*cli.DEMOS, "all"]:
        args = parser.parse_args([name])
        assert args.mdp_command == name and args.out == "runs/mdp" and args.seed == 0


@pytest.mark.parametrize("ns", [
    argparse.Namespace(mdp_command=None, out="x", seed=0),
    argparse.Namespace(mdp_command="nope", out="x", seed=0),
    argparse.Namespace(mdp_command="cirl", out="x", seed=-1),
])
def test_bad_input_exit_code_2_one_line(ns, capsys, tmp_path):
    ns.out = str(tmp_path / ns.out)
    assert cli.main(ns) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error" in err


def test_out_is_a_file(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("")
    assert cli.main(argparse.Namespace(mdp_command="cirl", out=str(f), seed=0)) == 2
    assert capsys.readouterr().err.count("\n") == 1


def _run(*argv):
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "pipeline.mdp.demos", *argv], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=120)


def test_standalone_module_runs_a_demo(tmp_path):
    proc = _run("mce", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    assert "RiskyPath" in proc.stdout
    assert (tmp_path / "mce.png").read_bytes()[:8] == PNG
    res = json.loads((tmp_path / "mce.json").read_text())
    assert res["forward"]["mce"]["p_risky"] < res["forward"]["maxent2008"]["p_risky"]


def test_standalone_bad_input_is_one_line(tmp_path):
    proc = _run("nope")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    proc = _run("ird", "--seed", "x")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
