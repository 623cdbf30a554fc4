"""Run manifests: what each finished stage read and wrote, so a changed input makes it (and what follows) stale.

``DIR/<stage>/manifest.json`` is written as the stage finishes, before its ``DONE`` marker:

* ``inputs``: the config the stage ran under: its own section, the seed, the world config, the evaluation it
  used (``EVALUATES``: ``eval`` or ``policy_eval``) and the sections it declares in ``READS``. Execution
  settings (``threads``, ``parallel_runs``) are left out: they change float rounding, not what was asked for;
* ``reads``: for each stage it reads (``registry.needs``) the digest of that stage's outputs when this one ran;
* ``outputs``: the sha256 of every file it wrote, and their digest.

A stage is *stale* when its recorded inputs differ from the config's, when a stage it read has other outputs
now (it was redone since), or when a stage it read is stale. ``DIR/<stage>/RUNNING`` (the process id) marks a
stage in progress; a directory without ``DONE`` whose process is gone was interrupted and is redone.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline.runtime import registry
from pipeline.runtime.config_io import to_dict
from pipeline.runtime.rundir import atomic_write_json, is_done, read_json

MANIFEST = "manifest.json"
RUNNING = "RUNNING"
_NOT_OUTPUTS = {MANIFEST, RUNNING, "DONE"}


def stage_inputs(cfg: Any, name: str, policy_eval: Any) -> dict[str, Any]:
    """The config stage ``name`` of run ``cfg`` runs under, by section (``policy_eval``: the resolved one)."""
    module = registry.load(name)
    inputs: dict[str, Any] = {name: to_dict(getattr(cfg, name)), "seed": cfg.seed, "world": to_dict(cfg.world)}
    evaluates = getattr(module, "EVALUATES", "")
    if evaluates:
        inputs[evaluates] = to_dict(policy_eval if evaluates == "policy_eval" else cfg.eval)
    for section in getattr(module, "READS", ()):
        inputs[section] = to_dict(getattr(cfg, section))
    return inputs


def output_hashes(stage_dir: Path) -> dict[str, str]:
    """sha256 of every file under ``stage_dir`` by relative path. Left out: the markers, the manifest, and the
    ``cache-*.arrow`` files that ``datasets`` adds to a saved dataset's folder when a later stage maps it."""
    hashes = {}
    for f in sorted(stage_dir.rglob("*")):
        rel = f.relative_to(stage_dir).as_posix()
        if f.is_file() and rel not in _NOT_OUTPUTS and not (f.name.startswith("cache-") and f.suffix == ".arrow"):
            h = hashlib.sha256()
            with f.open("rb") as fh:
                for chunk in iter(lambda: fh.read(1 << 20), b""):
                    h.update(chunk)
            hashes[rel] = h.hexdigest()
    return hashes


def digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()


def read_manifest(stage_dir: Path) -> dict[str, Any] | None:
    path = stage_dir / MANIFEST
    return read_json(path) if path.exists() else None


def write_manifest(stage_dir: Path, inputs: dict[str, Any], reads: Sequence[str]) -> None:
    """Record what the stage in ``stage_dir`` ran under, the outputs of the stages it read, and what it wrote."""
    out = stage_dir.parent
    read_digests = {}
    for need in reads:
        m = read_manifest(out / need)
        read_digests[need] = m["outputs"]["digest"] if m else None
    files = output_hashes(stage_dir)
    atomic_write_json(stage_dir / MANIFEST, {"inputs": inputs, "reads": read_digests,
                                             "outputs": {"digest": digest(files), "files": files}})


def mark_running(stage_dir: Path) -> None:
    (stage_dir / RUNNING).write_text(f"{os.getpid()}\n")


def clear_running(stage_dir: Path) -> None:
    (stage_dir / RUNNING).unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        return True
    return True


def flat(obj: Any, prefix: str = "") -> dict[str, Any]:
    """Nested mappings and lists as {dotted key: leaf}."""
    if isinstance(obj, dict):
        return {k: v for key, val in obj.items() for k, v in flat(val, f"{prefix}{key}.").items()} or {prefix[:-1]: {}}
    if isinstance(obj, list) and any(isinstance(v, (dict, list)) for v in obj):
        return {k: v for i, val in enumerate(obj) for k, v in flat(val, f"{prefix[:-1]}[{i}].").items()}
    return {prefix[:-1]: obj}


def differences(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """``key: old -> new`` for every leaf that differs between two input records."""
    a, b = flat(old), flat(new)
    return [f"{k}: {a.get(k, '(unset)')} -> {b.get(k, '(unset)')}"
            for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]


@dataclass(frozen=True)
class StageState:
    """A stage's state in a run directory: ``done``, ``stale``, ``missing`` or ``running``, and why."""

    name: str
    state: str
    why: tuple[str, ...] = ()


def stage_state(cfg: Any, out: Path, name: str, policy_eval: Any, earlier: dict[str, StageState]) -> StageState:
    """The state of stage ``name`` in ``out`` against config ``cfg``; ``earlier``: the states already judged of
    the stages before it (a stage that reads a stale one is stale)."""
    stage_dir = out / name
    if not stage_dir.is_dir():
        return StageState(name, "missing")
    if not is_done(stage_dir):
        marker = stage_dir / RUNNING
        pid = int(marker.read_text().strip() or 0) if marker.exists() else 0
        if pid and _alive(pid):
            return StageState(name, "running", (f"process {pid}",))
        return StageState(name, "missing", ("interrupted: redone from the start on the next run",))
    manifest = read_manifest(stage_dir)
    if manifest is None:
        return StageState(name, "done", ("no manifest (finished before manifests): not checked",))
    why = differences(manifest["inputs"], stage_inputs(cfg, name, policy_eval))
    for need, recorded in manifest.get("reads", {}).items():
        now = read_manifest(out / need)
        if now is not None and recorded is not None and now["outputs"]["digest"] != recorded:
            why.append(f"reads {need}, redone since")
        elif need in earlier and earlier[need].state in ("stale", "missing", "running"):
            why.append(f"reads {need}, which is {earlier[need].state}")
    return StageState(name, "stale" if why else "done", tuple(why))


def chain_states(cfg: Any, out: Path, stages: Sequence[str], policy_eval: Any) -> list[StageState]:
    """Every stage of ``stages`` (and any other stage directory in ``out``), in registry order."""
    names = [n for n in registry.stage_names() if n in stages or (out / n).is_dir()]
    states: dict[str, StageState] = {}
    for n in names:
        states[n] = stage_state(cfg, out, n, policy_eval, states)
    return list(states.values())
