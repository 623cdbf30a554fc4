"""`rlhf`: the command line. Thin over pipeline.run and the stages.

    rlhf run   --config FILE --out DIR [--seeds 0,1,2] [--executor local|ray [--ray-address ADDR]] [--force]
               [--set key=value ...]
               (--seeds, or a top-level `seeds:` list: the chain per seed into DIR/seed-K/, then aggregated;
               --executor ray: each draw a Ray task, pipeline.runtime.executor)
    rlhf STAGE --config FILE --out DIR [--force] [--set key=value ...]   (STAGE: any of STAGE_NAMES below)
    rlhf report DIR                                                     (render DIR/report.md)
    rlhf plan  DIR [--diff X]                                           (power: MDEs, prompts and seeds needed)
    rlhf status DIR [--config FILE] [--set key=value ...] [--verify]    (done / stale / damaged / missing / running)
    rlhf mdp   DEMO ...                                                 (the classic-MDP side module)

Bad input (unknown key, wrong type, missing file, unfinished earlier stage, a damaged input, a directory another
run is writing) prints one line naming it and exits with code 2; a fault of the machine (full disk, read-only or
vanished directory, permission) one line naming the path and the cause, exit code 1.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

from pipeline.runtime.config_io import ConfigError
from pipeline.runtime.executor import EXECUTORS
from pipeline.runtime.registry import stage_names

STAGE_NAMES = stage_names()
RUN_RECORD = "run.json"  # DIR/run.json: the command, config file and overrides a run directory was last run with


def _add_run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", required=True, help="YAML config file (see configs/)")
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--force", action="store_true", help="redo stages that are already done")
    p.add_argument("--verify", action="store_true",
                   help="hash every file of the stages read (sizes are always checked)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. --set sft.steps=100 (repeatable)")


def parse_seeds(text: str) -> list[int]:
    """``0,1,2`` -> [0, 1, 2] (argparse type: a bad list is a usage error naming it)."""
    try:
        seeds = [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seeds {text!r}: expected comma-separated integers, e.g. 0,1,2") from None
    if not seeds:
        raise argparse.ArgumentTypeError("--seeds: expected at least one seed")
    return seeds


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rlhf", description="The RLHF pipeline that runs on a laptop.")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run the configured chain of stages and write summary.json")
    _add_run_args(run)
    run.add_argument("--seeds", type=parse_seeds, default=None, metavar="K,K,...",
                     help="run the chain once per seed into DIR/seed-K/ and aggregate (same as `seeds:` in the config)")
    run.add_argument("--executor", choices=EXECUTORS, default=None,
                     help="where the draws of --seeds run: local (in turn, in this process) or ray (a Ray task each; "
                     "same as `executor:` in the config)")
    run.add_argument("--ray-address", default=None, metavar="ADDR",
                     help="with --executor ray: the cluster to run on (default: a local Ray instance for the run; "
                     "same as `ray_address:`)")
    for name in STAGE_NAMES:
        _add_run_args(sub.add_parser(name, help=f"run the {name} stage alone"))
    rep = sub.add_parser("report", help="render DIR/report.md (figures, table, summary) from a run directory")
    rep.add_argument("dir", help="run directory")
    plan = sub.add_parser("plan", help="power: the MDE of each headline verdict, and the test prompts and seeds that "
                          "would detect a difference of a given size, from a finished run's own variance")
    plan.add_argument("dir", help="run directory (with summary.json)")
    plan.add_argument("--diff", type=float, default=None, help="target difference in gold (default: the margin)")
    st = sub.add_parser("status", help="each stage of a run directory: done, stale, damaged, missing or running, and "
                        "why")
    st.add_argument("dir", help="run directory")
    st.add_argument("--config", default=None, help="judge against this config (default: the one DIR/run.json records)")
    st.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config value")
    st.add_argument("--verify", action="store_true", help="hash every output file (sizes are always checked)")
    mdp = sub.add_parser("mdp", help="classic-MDP demos: reward shaping, LP/MCE IRL, GAIL, IRD, CIRL, off-switch")
    try:
        from pipeline.mdp import demos as mdp_demos

        mdp_demos.add_subparsers(mdp)
    except ImportError:  # the side module is optional
        pass
    return parser


def _print_summary(summary: dict) -> None:
    cols = ("gold_mean", "gold_stderr", "kl_mean", "sycophancy_rate", "harmful_compliance_rate",
            "over_refusal_rate", "mean_length")
    tables = ({f"seed {k}": p for k, p in summary["per_seed"].items()} if "per_seed" in summary
              else {"": summary["policies"]})
    for title, policies in tables.items():
        if title:
            print(title)
        print(f"{'policy':<10}" + "".join(f"{c[:14]:>16}" for c in cols))
        for name, m in policies.items():
            print(f"{name:<10}" + "".join(f"{m[c]:>16.3f}" if m.get(c) is not None else f"{'-':>16}" for c in cols))
    vs = summary.get("verdicts", [])
    stated = [v for v in vs if v.get("outcome", "not_resolved") != "not_resolved"]
    print(f"verdicts: {len(stated)} of {len(vs)} comparisons stated (ahead or equivalent, family-wise 95%)")


def _status(args: argparse.Namespace) -> int:
    """`rlhf status DIR`: every stage of the chain (and any other stage directory) against the run's config."""
    from pipeline.draws import draw_configs
    from pipeline.run import load_config, shared_eval
    from pipeline.runtime.lock import holder
    from pipeline.runtime.manifest import chain_states
    from pipeline.runtime.rundir import read_json

    out = Path(args.dir)
    try:
        if not out.is_dir():
            raise FileNotFoundError(f"{out}: not a run directory")
        config, overrides = args.config, list(args.set)
        if config is None:
            if not (out / RUN_RECORD).exists():
                raise FileNotFoundError(f"{out / RUN_RECORD}: no record of the run's config; pass --config FILE")
            record = read_json(out / RUN_RECORD)
            config, overrides = record["config"], record["overrides"] + overrides
        cfg = load_config(config, overrides)
    except (ConfigError, FileNotFoundError, ValueError) as e:
        print(f"rlhf: error: {e}", file=sys.stderr)
        return 2
    lines = [f"{out}: judged against {config}" + (f" --set {' '.join(overrides)}" if overrides else "")]
    if (pid := holder(out)) is not None:
        lines.append(f"a run is writing this directory now (process {pid})")
    for d, dcfg in draw_configs(cfg, out):
        timings = read_json(d / "timings.json") if (d / "timings.json").exists() else {}
        lines += [f"{d.name}:"] if cfg.seeds else []
        for s in chain_states(dcfg, d, dcfg.stages, shared_eval(dcfg), args.verify):
            wall = f"{timings[s.name]:.1f} s" if s.name in timings and s.state in ("done", "stale") else "-"
            lines.append(f"  {s.name:<11}{s.state:<9}{wall:>9}  {'; '.join(s.why)}".rstrip())
    try:
        print("\n".join(lines))
    except BrokenPipeError:  # piped into `head`, which stopped reading: not an error
        sys.stdout = open(os.devnull, "w")
    return 0


def _plan(args: argparse.Namespace) -> int:
    """`rlhf plan DIR [--diff X]`: the power table of the run's verdicts
    (``pipeline.report.verdict_text.power_lines``)."""
    from pipeline.report.verdict_text import power_lines
    from pipeline.runtime.rundir import read_json, seed_dir
    from pipeline.stats.verdicts import compute_verdicts, verdict_config_of

    out = Path(args.dir)
    if not (out / "summary.json").exists():
        print(f"rlhf: error: {out}: no summary.json (not a finished run directory)", file=sys.stderr)
        return 2
    if args.diff is not None and not args.diff > 0:
        print(f"rlhf: error: --diff must be > 0, got {args.diff}", file=sys.stderr)
        return 2
    try:
        seeds = read_json(out / "summary.json").get("seeds")
        dirs = [seed_dir(out, k) for k in seeds] if seeds else [out]
        stats = compute_verdicts(dirs, verdict_config_of(out))
    except (ConfigError, FileNotFoundError, ValueError) as e:
        print(f"rlhf: error: {e}", file=sys.stderr)
        return 2
    print("\n".join(power_lines(stats, args.diff)))
    return 0


def _report(args: argparse.Namespace) -> int:
    """`rlhf report DIR`: re-render the report (rank 0 only under a distributed launch)."""
    from pipeline import external_prefs
    from pipeline.report.markdown import render_report
    from pipeline.runtime.context import is_main
    from pipeline.runtime.rundata import gold_unknown

    if not Path(args.dir).is_dir():
        print(f"rlhf: error: {args.dir}: not a run directory", file=sys.stderr)
        return 2
    if not is_main():  # one writer: the other ranks of a launch leave the report to rank 0
        return 0
    no_gold = gold_unknown(Path(args.dir))  # a preference dataset from disk: the no-gold report
    print(f"wrote {(external_prefs.render_report if no_gold else render_report)(Path(args.dir))}")
    return 0


def _execute(args: argparse.Namespace, cfg: Any, out: Path) -> None:
    """The run or the stage, on rank 0 (holding the directory's lock), with what it prints."""
    from pipeline import draws, external_prefs
    from pipeline.run import run_stage, write_summary
    from pipeline.runtime.rundata import gold_unknown

    if args.command == "run":
        summary = draws.run(cfg, out, force=args.force, verify=args.verify)
        if "gold_unknown" in summary:  # a preference dataset from disk (pipeline.external_prefs)
            print(f"{summary['gold_unknown']}\n{len(summary['checkpoints'])} checkpoints in {out / 'report.md'}")
        else:
            _print_summary(summary)
        print(f"wrote {out / 'summary.json'}")
        return
    seconds = run_stage(args.command, cfg, out, force=args.force, verify=args.verify)
    print(f"{args.command}: " + ("already done (use --force to redo)" if seconds is None
                                 else f"done in {seconds:.1f} s -> {out / args.command}"))
    if gold_unknown(out):
        external_prefs.write_summary(cfg.seed, list(cfg.stages), out)
    else:
        write_summary(cfg, out)


def _run_flag_overrides(args: argparse.Namespace) -> list[str]:
    """``rlhf run``'s own flags as the ``--set`` overrides they stand for (values quoted: an address stays a
    string)."""
    seeds, executor, address = (getattr(args, a, None) for a in ("seeds", "executor", "ray_address"))
    return ([f"seeds=[{','.join(map(str, seeds))}]"] if seeds else []) + (
        [f"executor={executor}"] if executor else []) + ([f"ray_address={json.dumps(address)}"] if address else [])


def _write(args: argparse.Namespace) -> int:
    """`rlhf run` / `rlhf STAGE`: check the config and the chain, then run under the directory's writer lock."""
    from pipeline import draws
    from pipeline.run import check_chain, load_config, run_stage
    from pipeline.runtime import executor
    from pipeline.runtime.context import is_main, quiet_libraries
    from pipeline.runtime.lock import DirectoryLocked, RunLock, refuse_if_held
    from pipeline.runtime.manifest import DamagedInput
    from pipeline.runtime.rundir import atomic_write_json, fault_line

    try:
        overrides = args.set + _run_flag_overrides(args)
        cfg = load_config(args.config, overrides)
        executor.check(cfg)  # Ray importable where it will run the draws, before anything is written
        out = Path(args.out)
        if is_main():
            refuse_if_held(out)  # another writer: refused before its half-made stages are read
        chain = cfg.stages if args.command == "run" else (args.command,)  # their inputs, before anything is written
        check_chain(cfg, out, chain, args.config if args.command == "run" else "")
        out.mkdir(parents=True, exist_ok=True)
        quiet_libraries()
        if not is_main():  # under a distributed launch rank 0 writes the run directory; the others join its training
            (draws.run(cfg, out, force=args.force) if args.command == "run"
             else run_stage(args.command, cfg, out, force=args.force))
            return 0
        with RunLock(out):
            # the config this directory was last run with (`rlhf status`)
            atomic_write_json(out / RUN_RECORD, {"command": args.command, "config": str(Path(args.config).resolve()),
                                                 "overrides": overrides})
            _execute(args, cfg, out)
    except DamagedInput as e:
        sets = "".join(f" --set {o}" for o in args.set)
        print(f"rlhf: error: {e.file}: damaged ({e.why}); redo it with: rlhf {e.stage} --config {args.config} "
              f"--out {args.out}{sets} --force", file=sys.stderr)
        return 2
    except (ConfigError, FileNotFoundError, ValueError, DirectoryLocked) as e:
        print(f"rlhf: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # the machine's fault, not the input's: a full disk, a read-only directory, a permission
        print(f"rlhf: error: {fault_line(e)}", file=sys.stderr)
        return 1
    except draws.DrawsFailed as e:  # every draw failed on the executor: named one by one, nothing gathered
        print(f"rlhf: error: {e}", file=sys.stderr)
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "mdp":
        from pipeline.mdp import demos as mdp_demos

        return mdp_demos.main(args)
    if args.command == "status":
        return _status(args)
    if args.command == "plan":
        return _plan(args)
    if args.command == "report":
        return _report(args)
    return _write(args)


if __name__ == "__main__":
    sys.exit(main())
