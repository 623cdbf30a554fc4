"""``rlhf mdp`` sub-commands: demos that print results, write JSON and draw figures.

Each demo writes ``<out>/<demo>.json`` and ``<out>/<demo>*.png``; ``all`` runs
every demo and also writes ``<out>/results.json``.  Standalone use:
``python -m pipeline.mdp.demos shaping --out /tmp/x``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

DEMOS: dict[str, str] = {
    "shaping": "potential-based reward shaping and its failure modes",
    "irl": "LP-IRL, MCE IRL and tabular GAIL on a gridworld",
    "mce": "MCE IRL (Ziebart 2010) against the MaxEnt 2008 form on RiskyPath",
    "ird": "inverse reward design on the lava gridworld",
    "cirl": "a CIRL game: pedagogic human vs demonstrator",
    "offswitch": "the off-switch game: Delta analytically and by simulation",
}


class UsageError(Exception):
    """Bad user input; reported as one line on stderr with exit code 2."""


def add_subparsers(parser: argparse.ArgumentParser) -> None:
    """Add the demo sub-commands (and ``all``) to the ``rlhf mdp`` parser."""
    sub = parser.add_subparsers(dest="mdp_command", metavar="DEMO")
    for name, text in [*DEMOS.items(), ("all", "run every demo")]:
        p = sub.add_parser(name, help=text, description=text)
        p.add_argument("--out", default="runs/mdp", help="folder for PNG figures and JSON")
        p.add_argument("--seed", type=int, default=0, help="seed for every random generator")


def write_json(path: Path, data: Any) -> None:
    """Atomic JSON write (temp file in the same folder, then ``os.replace``)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(data, fh, indent=2, default=_plain)
            fh.write("\n")
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _plain(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def _public(d: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in d.items() if not k.startswith("_")}


def _table(title: str, rows: list[tuple[str, Any]]) -> None:
    print(f"== {title}")
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        v = f"{v:.4g}" if isinstance(v, float) else v
        print(f"  {k:<{width}}  {v}")


# ----------------------------------------------------------------------------- demos


def demo_shaping(out: Path, seed: int) -> dict[str, Any]:
    from pipeline.mdp import plots, shaping

    inv = shaping.random_invariance(n_mdps=5, seed=seed)
    g_star = shaping.grzes_threshold()
    grzes = {tag: {"gamma": g,
                   "action_phi_terminal_kept": shaping.grzes_action(gamma=g, terminal_zero=False),
                   "action_phi_terminal_zero": shaping.grzes_action(gamma=g, terminal_zero=True)}
             for tag, g in (("below", g_star - 1e-3), ("above", g_star + 1e-3))}
    ng = shaping.counterexample_trials(n=200, seed=seed)
    bike = shaping.bicycle_experiment(seed=seed)
    speed = shaping.learning_speed(seed=seed)
    wie = [shaping.wiewiora_check(seed=seed + k) for k in range(3)]
    res = {
        "invariance": {"max_q_error": max(r["q_star"] for r in inv),
                       "max_adv_error": max(max(r["adv_star"], r["adv_random"]) for r in inv),
                       "policy_changes": sum(r["policy_changed"] for r in inv), "n_mdps": len(inv)},
        "grzes": {"threshold": g_star, **grzes},
        "ng_counterexample": ng,
        "bicycle": bike,
        "learning_speed": {k: {kk: vv for kk, vv in v.items() if kk != "mean_episode_length"}
                           for k, v in speed.items()},
        "wiewiora": {"same_actions": all(w["same_actions"] for w in wie),
                     "max_update_error": max(w["max_update_error"] for w in wie),
                     "n_updates": sum(w["n_updates"] for w in wie)},
    }
    sparse = shaping.make_grid(shaping.SPARSE_LAYOUT, gamma=1.0, rewards={"G": 1.0})
    phi = shaping.distance_potential(grid=sparse)
    bgrid = shaping.bicycle_grid()
    plots.shaping_figure(
        out / "shaping.png", grid=sparse, phi=phi,
        F=shaping.potential_shaping(mdp=sparse.mdp, phi=phi),
        curves={k: v["mean_episode_length"] for k, v in speed.items()}, bicycle=bgrid,
        bicycle_paths={"heading bonus (circles)": bike["heading_bonus"]["greedy_path"],
                       "potential shaping": bike["potential"]["greedy_path"]})
    _table("reward shaping", [
        ("max |Q*' - (Q* - Phi)| (5 random MDPs)", res["invariance"]["max_q_error"]),
        ("max |A' - A|", res["invariance"]["max_adv_error"]),
        ("optimal policy changes", res["invariance"]["policy_changes"]),
        ("Grzes flip threshold gamma*", f"{g_star:.6f} (10/99 = {10 / 99:.6f})"),
        ("action at gamma* -/+ 1e-3, Phi(T) kept (0 = r 100)",
         f"{grzes['below']['action_phi_terminal_kept']} / {grzes['above']['action_phi_terminal_kept']}"),
        ("action at gamma* -/+ 1e-3, Phi(T) = 0",
         f"{grzes['below']['action_phi_terminal_zero']} / {grzes['above']['action_phi_terminal_zero']}"),
        ("NHR counterexample: flip iff Delta > 0",
         f"{round(ng['flip_iff_delta_positive'] * ng['trials'])}/{ng['trials']} random F "
         f"({ng['flips']} flips); potential F: {ng['potential_flips']} flips"),
        ("bicycle reaches goal: heading bonus", bike["heading_bonus"]["q_learning_reaches_goal"]),
        ("bicycle reaches goal: potential", bike["potential"]["q_learning_reaches_goal"]),
        ("Wiewiora: same actions, max update error",
         f"{res['wiewiora']['same_actions']}, {res['wiewiora']['max_update_error']:.2e}"),
        ("episodes to greedy goal: unshaped", speed["unshaped"]["mean_episodes"]),
        ("episodes to greedy goal: Phi = -distance", speed["potential"]["mean_episodes"]),
    ])
    return res


def demo_irl(out: Path, seed: int) -> dict[str, Any]:
    from pipeline.mdp import irl, plots

    res = irl.irl_experiment(seed=seed)
    arr = res["_arrays"]
    plots.irl_figure(out / "irl.png", grid=arr["grid"],
                     occupancies={"expert": arr["rho_E"], "MCE IRL": arr["rho_mce"],
                                  "GAIL": arr["rho_gail"]},
                     gaps={"MCE IRL": res["mce"]["gap_curve"],
                           "GAIL": res["gail"]["gap_curve"]})
    _table("inverse RL", [
        ("LP-IRL: expert optimal under recovered r", res["lp_irl"]["expert_optimal"]),
        ("LP-IRL: share of states strictly optimal", res["lp_irl"]["strictly_optimal_share"]),
        ("uniform policy occupancy L1 gap", res["uniform_occupancy_gap"]),
        ("LP-IRL: min expert margin / tolerance",
         f"{res['lp_irl']['min_expert_margin']:.3g} / {res['lp_irl']['tolerance']:.3g}"),
        ("MCE IRL occupancy L1 gap", res["mce"]["occupancy_gap"]),
        ("GAIL occupancy L1 gap: start", res["gail"]["occupancy_gap_start"]),
        ("GAIL occupancy L1 gap: end", res["gail"]["occupancy_gap_end"]),
    ])
    return _public(res)


def demo_mce(out: Path, seed: int) -> dict[str, Any]:
    from pipeline.mdp import mce, plots

    res = mce.mce_vs_2008_experiment()
    fw, inv = res["forward"], res["inverse_from_mce_demos"]
    plots.mce_figure(out / "mce.png", rows={
        "MCE expert": fw["mce"], "2008 expert": fw["maxent2008"],
        "MCE fit": inv["mce"], "2008 fit": inv["maxent2008"]})
    _table("MCE (Ziebart 2010) vs MaxEnt 2008 on RiskyPath", [
        ("P(risky | s0): MCE / 2008",
         f"{fw['mce']['p_risky']:.3g} / {fw['maxent2008']['p_risky']:.3g}"),
        ("Q(s0, risky): MCE E[V] / 2008 log E[exp V]",
         f"{fw['mce']['Q_risky']:.4g} / {fw['maxent2008']['Q_risky']:.4g}"),
        ("Q(s0, safe) (deterministic: equal)",
         f"{fw['mce']['Q_safe']:.4g} / {fw['maxent2008']['Q_safe']:.4g}"),
        ("expected return: MCE / 2008",
         f"{fw['mce']['expected_return']:.4g} / {fw['maxent2008']['expected_return']:.4g}"),
        ("fit to MCE demos, occupancy gap in true dynamics: MCE / 2008",
         f"{inv['mce']['occupancy_gap_in_true_dynamics']:.3g} / "
         f"{inv['maxent2008']['occupancy_gap_in_true_dynamics']:.3g}"),
        ("fit to MCE demos, P(risky | s0): MCE / 2008",
         f"{inv['mce']['p_risky']:.3g} / {inv['maxent2008']['p_risky']:.3g}"),
    ])
    return _public(res)


def demo_ird(out: Path, seed: int) -> dict[str, Any]:
    from pipeline.mdp import ird, plots

    res = ird.ird_experiment(seed=seed, maxent_likelihood=True)
    arr = res["_arrays"]
    mx = res["maxent_likelihood"]
    plots.ird_figure(out / "ird.png", grid=arr["grid"], literal=arr["literal"], ird=arr["ird"],
                     per_state=arr["per_state"])
    _table("inverse reward design", [
        ("test maps", res["n_test_maps"]),
        ("share through lava: literal proxy", res["lava_share_literal"]),
        ("share through lava: IRD (relative worst case)", res["lava_share_ird"]),
        ("share through lava: IRD (plain worst case)", res["lava_share_ird_plain_min"]),
        ("share through lava: IRD (per-state worst case, lecture)",
         res["lava_share_ird_per_state"]),
        ("target reach: literal / relative / plain / per-state",
         " / ".join(f"{res['target_reach'][k]:.3g}" for k in ird.PLANNERS)),
        ("posterior std of lava weight", res["posterior_std"]["lava"]),
        ("MaxEnt likelihood: posterior std of dirt / grass weight",
         f"{mx['posterior_std']['dirt']:.3g} / {mx['posterior_std']['grass']:.3g}"),
        ("MaxEnt likelihood: lava share / target reach, relative IRD",
         f"{mx['lava_share']['ird_relative']:.3g} / {mx['target_reach']['ird_relative']:.3g}"),
        ("IRD = proxy behaviour in training", res["ird_matches_proxy_in_training"]),
    ])
    return _public(res)


def demo_cirl(out: Path, seed: int) -> dict[str, Any]:
    from pipeline.mdp import cirl, plots

    res = cirl.cirl_experiment()
    plots.cirl_figure(out / "cirl.png", values={
        name: {"human": res[f"human_reward_{name}"], "robot": res[f"robot_value_{name}"],
               "joint": res[f"joint_value_{name}"]} for name in ("pedagogic", "demonstrator")})
    _table("CIRL", [
        ("pedagogic human (theta -> move)", res["pedagogic_human"]),
        ("demonstrator (theta -> move)", res["demonstrator_human"]),
        ("joint value: pedagogic / demonstrator",
         f"{res['joint_value_pedagogic']:g} / {res['joint_value_demonstrator']:g}"),
        ("robot value: pedagogic / demonstrator",
         f"{res['robot_value_pedagogic']:g} / {res['robot_value_demonstrator']:g}"),
    ])
    return res


def demo_offswitch(out: Path, seed: int) -> dict[str, Any]:
    from pipeline.mdp import cirl, plots

    res = cirl.offswitch_experiment(seed=seed)
    plots.offswitch_figure(out / "offswitch.png", stds=res["stds"],
                           deltas=res["delta_by_temperature"], mean=res["gaussian_mean"])
    u = res["uniform_-40_60"]
    d = res["delta_by_temperature"]
    _table("off-switch game", [
        ("Delta, U ~ U[-40, 60], analytic", u["analytic"]),
        ("Delta, U ~ U[-40, 60], Monte Carlo", u["monte_carlo"]),
        ("Delta, point mass", res["point_mass_delta"]),
        ("Delta, N(1, 5^2), rational / temp 4", f"{d['0.0'][-1]:.4g} / {d['4.0'][-1]:.4g}"),
        ("Delta, N(1, 0.2^2), rational / temp 4", f"{d['0.0'][1]:.4g} / {d['4.0'][1]:.4g}"),
    ])
    return res


RUNNERS: dict[str, Callable[[Path, int], dict[str, Any]]] = {
    "shaping": demo_shaping, "irl": demo_irl, "mce": demo_mce, "ird": demo_ird,
    "cirl": demo_cirl, "offswitch": demo_offswitch,
}


def _run(name: str, out: Path, seed: int) -> dict[str, Any]:
    res = RUNNERS[name](out, seed)
    write_json(out / f"{name}.json", res)
    return res


def main(args: argparse.Namespace) -> int:
    """Dispatch ``rlhf mdp <demo>``; returns 0 on success, 2 on bad input."""
    try:
        command = getattr(args, "mdp_command", None)
        if command not in (*DEMOS, "all"):
            raise UsageError(f"choose a demo: {', '.join([*DEMOS, 'all'])}")
        seed = getattr(args, "seed", 0)
        if not isinstance(seed, int) or seed < 0:
            raise UsageError(f"--seed must be a non-negative integer, got {seed!r}")
        out = Path(getattr(args, "out", "runs/mdp"))
        if out.exists() and not out.is_dir():
            raise UsageError(f"--out {out} exists and is not a directory")
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UsageError(f"cannot create --out {out}: {exc.strerror or exc}") from None
        if not os.access(out, os.W_OK):
            raise UsageError(f"--out {out} is not writable")
    except UsageError as exc:
        print(f"rlhf mdp: error: {exc}", file=sys.stderr)
        return 2
    names = list(DEMOS) if command == "all" else [command]
    results = {name: _run(name, out, seed) for name in names}
    if command == "all":
        write_json(out / "results.json", results)
    print(f"wrote {', '.join(f'{n}.json' for n in names)} and figures to {out}")
    return 0


class _OneLineParser(argparse.ArgumentParser):
    """Standalone parser whose errors are a single stderr line, exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _OneLineParser(prog="python -m pipeline.mdp.demos", description=__doc__)
    add_subparsers(parser)
    return parser


if __name__ == "__main__":
    sys.exit(main(build_parser().parse_args()))
