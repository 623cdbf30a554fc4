"""Run manifests: what each finished stage read and wrote, so a changed input makes it (and what follows) stale.

``DIR/<stage>/manifest.json`` is written as the stage finishes, before its ``DONE`` marker:

* ``inputs``: the config the stage ran under: its own section, the seed, the world config, the evaluation it
  used (``EVALUATES``: ``eval`` or ``policy_eval``) and the sections it declares in ``READS``. Execution
  settings (``threads``, ``parallel_runs``) are left out: they change float rounding, not what was asked for;
* ``reads``: for each stage it reads (``registry.needs``) the digest of that stage's outputs when this one ran;
* ``outputs``: the sha256 and the size of every file it wrote, and their digest.

A finished stage is *damaged* when a file its manifest lists is missing or has another size (always checked: a
``stat`` per file), or another content (checked for files under ``CHEAP_HASH_BYTES``, for every file with
``--verify``). A damaged stage is redone by ``rlhf run``; a stage that reads a damaged one refuses to start.

A stage is *stale* when its recorded inputs differ from the config's (a field its record lacks counts only when
it is not at its default), when a stage it read has other outputs now (it was redone since), or when a stage it
read is stale. ``DIR/<stage>/RUNNING`` (the process id) marks a
stage in progress; a directory without ``DONE`` whose process is gone was interrupted and is redone.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline.runtime import registry
from pipeline.runtime.config_io import to_dict
from pipeline.runtime.rundir import atomic_write_json, is_done, read_json

MANIFEST = "manifest.json"
CHEAP_HASH_BYTES = 1 << 20  # files smaller than this are hashed on every check, larger ones with --verify
RUNNING = "RUNNING"
_NOT_OUTPUTS = {MANIFEST, RUNNING, "DONE"}


def input_sections(cfg: Any, name: str, policy_eval: Any) -> dict[str, Any]:
    """The config objects stage ``name`` of run ``cfg`` runs under, by section (``policy_eval``: the resolved
    one): its own section, the seed, the world, the evaluation it uses and the sections it ``READS``."""
    module = registry.load(name)
    sections: dict[str, Any] = {name: getattr(cfg, name), "seed": cfg.seed, "world": cfg.world}
    evaluates = getattr(module, "EVALUATES", "")
    if evaluates:
        sections[evaluates] = policy_eval if evaluates == "policy_eval" else cfg.eval
    for section in getattr(module, "READS", ()):
        sections[section] = getattr(cfg, section)
    return sections


def stage_inputs(cfg: Any, name: str, policy_eval: Any) -> dict[str, Any]:
    """The config stage ``name`` of run ``cfg`` runs under, as plain data by section (``input_sections``)."""
    return {k: to_dict(v) for k, v in input_sections(cfg, name, policy_eval).items()}


def _sha256(f: Path) -> str:
    h = hashlib.sha256()
    with f.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _output_files(stage_dir: Path) -> list[tuple[str, Path]]:
    """(relative path, file) of every output under ``stage_dir``. Left out: the markers, the manifest, and the
    ``cache-*.arrow`` files that ``datasets`` adds to a saved dataset's folder when a later stage maps it."""
    return [(f.relative_to(stage_dir).as_posix(), f) for f in sorted(stage_dir.rglob("*"))
            if f.is_file() and f.relative_to(stage_dir).as_posix() not in _NOT_OUTPUTS
            and not (f.name.startswith("cache-") and f.suffix == ".arrow")]


def output_hashes(stage_dir: Path) -> dict[str, str]:
    """sha256 of every output file under ``stage_dir`` by relative path."""
    return {rel: _sha256(f) for rel, f in _output_files(stage_dir)}


def damaged(stage_dir: Path, verify: bool = False) -> tuple[Path, str] | None:
    """The first output of a finished stage that is not what its manifest recorded, and how: missing, another size,
    or (files under ``CHEAP_HASH_BYTES``, or every file with ``verify``) another content. None when all match, or
    when the stage has no manifest (nothing to check against)."""
    manifest = read_manifest(stage_dir)
    if manifest is None:
        return None
    sizes = manifest["outputs"].get("sizes", {})
    for rel, sha in manifest["outputs"]["files"].items():
        f = stage_dir / rel
        if not f.is_file():
            return f, "missing"
        size = f.stat().st_size
        if rel in sizes and size != sizes[rel]:
            return f, f"{size} bytes, {sizes[rel]} when the stage wrote it"
        if (verify or size < CHEAP_HASH_BYTES) and _sha256(f) != sha:
            return f, "its content differs from what the stage wrote"
    return None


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
    found = _output_files(stage_dir)
    files = {rel: _sha256(f) for rel, f in found}
    sizes = {rel: f.stat().st_size for rel, f in found}
    atomic_write_json(stage_dir / MANIFEST, {"inputs": inputs, "reads": read_digests,
                                             "outputs": {"digest": digest(files), "files": files, "sizes": sizes}})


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


def differences(old: dict[str, Any], new: dict[str, Any], sections: dict[str, Any] | None = None) -> list[str]:
    """``key: old -> new`` for every leaf that differs between two input records. With ``sections`` (the config
    objects the new record was made from, by top-level key) a leaf the old record lacks whose new value is its
    field's default is no difference: a field added to a config defaults to what the code did before it existed."""
    a, b = flat(old), flat(new)
    return [f"{k}: {a.get(k, '(unset)')} -> {b.get(k, '(unset)')}" for k in sorted(set(a) | set(b))
            if a.get(k) != b.get(k) and not (k not in a and sections is not None and _is_default(sections, k, b[k]))]


_SEGMENT = re.compile(r"([^.\[\]]+)((?:\[\d+\])*)")


def _is_default(sections: dict[str, Any], key: str, value: Any) -> bool:
    """Whether dotted ``key`` (``flat``'s, e.g. ``ppo.runs[0].monitor``) names a dataclass field of the config
    objects in ``sections`` whose default, as plain data, equals ``value``."""
    parts = key.split(".")
    obj = sections.get(parts[0])
    for i, part in enumerate(parts[1:], start=1):
        m = _SEGMENT.fullmatch(part)
        if m is None or not dataclasses.is_dataclass(obj):
            return False
        found = {f.name: f for f in dataclasses.fields(obj)}.get(m.group(1))
        if found is None:
            return False
        if i == len(parts) - 1 and not m.group(2):
            if found.default is not dataclasses.MISSING:
                return to_dict(found.default) == value
            if found.default_factory is not dataclasses.MISSING:
                return to_dict(found.default_factory()) == value
            return False
        obj = getattr(obj, found.name)
        for index in re.findall(r"\[(\d+)\]", m.group(2)):
            if not isinstance(obj, (list, tuple)) or int(index) >= len(obj):
                return False
            obj = obj[int(index)]
    return False


@dataclass(frozen=True)
class StageState:
    """A stage's state in a run directory: ``done``, ``stale``, ``damaged``, ``missing`` or ``running``, and why."""

    name: str
    state: str
    why: tuple[str, ...] = ()


def stage_state(cfg: Any, out: Path, name: str, policy_eval: Any, earlier: dict[str, StageState],
                verify: bool = False) -> StageState:
    """The state of stage ``name`` in ``out`` against config ``cfg``; ``earlier``: the states already judged of
    the stages before it (a stage that reads a stale or damaged one is stale); ``verify``: hash every output."""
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
    if (bad := damaged(stage_dir, verify)) is not None:
        return StageState(name, "damaged", (f"{bad[0]}: {bad[1]}",))
    why = differences(manifest["inputs"], stage_inputs(cfg, name, policy_eval), input_sections(cfg, name, policy_eval))
    for need, recorded in manifest.get("reads", {}).items():
        now = read_manifest(out / need)
        if now is not None and recorded is not None and now["outputs"]["digest"] != recorded:
            why.append(f"reads {need}, redone since")
        elif need in earlier and earlier[need].state in ("stale", "damaged", "missing", "running"):
            why.append(f"reads {need}, which is {earlier[need].state}")
    return StageState(name, "stale" if why else "done", tuple(why))


def chain_states(cfg: Any, out: Path, stages: Sequence[str], policy_eval: Any, verify: bool = False
                 ) -> list[StageState]:
    """Every stage of ``stages`` (and any other stage directory in ``out``), in registry order. A linked stage
    directory (a draw's link to the stages it shares) is judged where it lives."""
    names = [n for n in registry.stage_names() if n in stages or ((out / n).is_dir() and not (out / n).is_symlink())]
    states: dict[str, StageState] = {}
    for n in names:
        states[n] = stage_state(cfg, out, n, policy_eval, states, verify)
    return list(states.values())


class DamagedInput(ValueError):
    """A stage's input is not what its stage wrote: ``stage`` names the stage to redo, ``file`` the damaged file."""

    def __init__(self, stage: str, file: Path, why: str) -> None:
        super().__init__(f"{file}: damaged ({why}); redo stage {stage} with --force")
        self.stage, self.file, self.why = stage, file, why


def check_inputs(out: Path, reads: Sequence[str], verify: bool = False) -> None:
    """Raise ``DamagedInput`` for the first finished stage of ``reads`` in ``out`` whose outputs are damaged."""
    for need in reads:
        if is_done(out / need) and (bad := damaged(out / need, verify)) is not None:
            raise DamagedInput(need, *bad)
