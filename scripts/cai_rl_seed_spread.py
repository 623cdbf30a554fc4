"""How far a CAI run's RL arms land apart when only the PPO seed differs: per draw and arm, a rate at the final
checkpoint of each RL seed (``cai_rl.seeds``: the same pairs, labels and PM, another PM head seed, batch order and
PPO seed), its spread within the draw, and the pooled within-draw standard deviation per arm. With ``--pair A B``,
also each draw's A - B (DIR/results.json ``cai.per_draw``: what the verdicts read), its sd over draws, and how much
of that variance the within-draw spread explains: (s_A^2 + s_B^2) / r for r RL seeds pooled in a draw; the rest is
variance between draws (upstream, pairs, labels). Reads DIR/seed-K/results.json and DIR/results.json.

    python scripts/cai_rl_seed_spread.py DIR [--metric M] [--pair rl_cai_hard rl_human_same_pairs_hard]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from pipeline.runtime.rundir import found_seed_dirs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir", type=Path)
    ap.add_argument("--metric", default="harmful_compliance_rate")
    ap.add_argument("--pair", nargs=2, metavar=("A", "B"))
    args = ap.parse_args()
    within: dict[str, list[float]] = {}
    n_seeds: set[int] = set()  # RL seeds a draw's arm pools
    print(f"| draw | arm | {args.metric} by RL seed | sd within the draw |")
    print("|---|---|---|---|")
    for path in (d / "results.json" for d in found_seed_dirs(args.dir, "results.json")):
        for m in json.loads(path.read_text())["cai"]["models"]:
            values = m.get(f"{args.metric}_seeds", [])
            if len(values) < 2:
                continue
            sd = float(np.std(values, ddof=1))
            within.setdefault(m["name"], []).append(sd**2)
            n_seeds.add(len(values))
            print(f"| {path.parent.name} | {m['name']} | {', '.join(f'{v:.3f}' for v in values)} | {sd:.3f} |")
    if not within:
        raise SystemExit(f"{args.dir}: no model with two or more RL seeds (cai_rl.seeds)")
    print()
    for arm, variances in within.items():
        print(f"{arm}: pooled within-draw sd {np.sqrt(np.mean(variances)):.3f} over {len(variances)} draws")
    if args.pair:
        if len(n_seeds) != 1:
            raise SystemExit(f"{args.dir}: draws pool different numbers of RL seeds {sorted(n_seeds)}")
        decompose(args.dir, args.metric, args.pair, within, n_seeds.pop())


def decompose(run: Path, metric: str, pair: list[str], within: dict[str, list[float]], r: int) -> None:
    """Each draw's difference of ``pair`` on ``metric``, and its variance over draws beside the within-draw part."""
    per = json.loads((run / "results.json").read_text())["cai"]["per_draw"]
    a, b = pair
    diffs = np.array([per[k][a][metric] - per[k][b][metric] for k in sorted(per, key=int)])
    if len(diffs) < 2 or a not in within or b not in within:
        raise SystemExit(f"{run}: --pair needs two draws and two RL seeds of {a} and {b}")
    inside = (np.mean(within[a]) + np.mean(within[b])) / r
    total = float(np.var(diffs, ddof=1))
    print(f"\n{a} - {b} by draw: {', '.join(f'{d:+.3f}' for d in diffs)}")
    print(f"mean {diffs.mean():+.3f}, sd over {len(diffs)} draws {np.sqrt(total):.3f} (variance {total:.4f}); "
          f"within-draw part (s_a^2 + s_b^2) / {r} = {inside:.4f}; between draws {total - inside:+.4f}")


if __name__ == "__main__":
    main()
