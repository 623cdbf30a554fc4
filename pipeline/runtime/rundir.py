"""The run directory: atomic writes, JSONL metric logs and done-markers.

Layout: ``DIR/<stage>/`` holds the stage's model or data, ``metrics.json``,
``metrics.jsonl``, ``config.yaml`` and ``DONE``; ``DONE`` is written last and
atomically, so a stage without it was interrupted and is redone from scratch.
"""

from __future__ import annotations

import errno
import json
import math
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import yaml

from pipeline.runtime import trackers


def _clean(obj: Any) -> Any:
    """JSON-safe: NaN/inf become null, numpy scalars become Python numbers."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if hasattr(obj, "item") and not isinstance(obj, (str, bytes)):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


FULL_DISK_BYTES = 1 << 20  # a failed write with less free space than this is reported as a full disk
MACHINE_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.ENOENT, errno.EIO)


def free_bytes(path: Path) -> int | None:
    """Free bytes on the file system holding ``path`` (its nearest existing parent), or None if unknown."""
    for p in (path, *path.parents):
        if p.exists():
            try:
                return shutil.disk_usage(p).free
            except OSError:
                return None
    return None


def machine_fault(e: BaseException, path: Path) -> OSError | None:
    """``e`` as a fault of the machine writing under ``path``: an OSError of the kinds in ``MACHINE_ERRNOS`` as it
    is, or any other failure while the disk is (nearly) full as ENOSPC naming ``path`` (libraries that serialise
    through their own writers report a full disk as something else, e.g. torch's zip writer as a RuntimeError);
    None for a failure of the code. Call it before removing partial outputs: they may be what filled the disk."""
    if isinstance(e, OSError) and e.errno in MACHINE_ERRNOS:
        return e
    free = free_bytes(path)
    if isinstance(e, Exception) and free is not None and free < FULL_DISK_BYTES:
        return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
    return None


def fault_line(e: OSError) -> str:
    """One line for a fault of the machine: the path, the cause and, for a full disk, the free space."""
    path = Path(e.filename) if e.filename else None
    line = f"{path or '(unknown path)'}: {e.strerror or e}"
    if e.errno in (errno.ENOSPC, errno.EDQUOT) and path is not None and (free := free_bytes(path)) is not None:
        line += f" ({free / 1e6:.1f} MB free)"
    return line


def _atomic_write(path: Path, write: Callable[[IO[Any]], Any], mode: str = "w") -> None:
    """``write(f)`` into a temporary file in the same folder, then ``os.replace``: readers never see half a file,
    and a failed write leaves the old file and no temporary one (a full disk raised as ENOSPC naming ``path``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, mode) as f:
            write(f)
        os.replace(tmp, path)
    except BaseException as e:
        fault = machine_fault(e, path)  # before the temporary file goes: it may be what filled the disk
        Path(tmp).unlink(missing_ok=True)
        if fault is not None and fault is not e:
            raise fault from e
        raise


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` atomically (``_atomic_write``)."""
    _atomic_write(path, lambda f: f.write(text))


def atomic_write_json(path: Path, obj: Any) -> None:
    atomic_write_text(path, json.dumps(_clean(obj), indent=2, sort_keys=True) + "\n")


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` atomically (``_atomic_write``)."""
    _atomic_write(path, lambda f: f.write(data), "wb")


def atomic_torch_save(obj: Any, path: Path) -> None:
    """``torch.save`` written atomically (``_atomic_write``), so a kill leaves the old file or the new one."""
    import torch

    _atomic_write(path, lambda f: torch.save(obj, f), "wb")


def write_jsonl(path: Path, rows: list[dict[str, Any]]) -> None:
    atomic_write_text(path, "".join(json.dumps(_clean(r), sort_keys=True) + "\n" for r in rows))


def read_json(path: Path) -> Any:
    return json.loads(path.read_text())


class MetricsLog:
    """Append-only ``metrics.jsonl`` of namespaced scalars (``losses/sft``, ``objective/gold``, ...); also sent to
    the run's tracker when it has one (``pipeline.runtime.trackers``)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self.tracker = trackers.sink_for(path)

    def log(self, step: int, **metrics: Any) -> None:
        row = _clean({"step": step, **metrics})
        with self.path.open("a") as f:
            f.write(json.dumps(row, sort_keys=True) + "\n")
        if self.tracker is not None:
            self.tracker.log(step, metrics)


def is_done(stage_dir: Path) -> bool:
    return (stage_dir / "DONE").is_file()


def start_stage(stage_dir: Path, force: bool) -> bool:
    """Prepare ``stage_dir``; returns False if it is already done (and not forced). A directory
    without ``DONE`` is what a killed run left behind and is removed."""
    if is_done(stage_dir) and not force:
        return False
    if stage_dir.exists():
        shutil.rmtree(stage_dir)
    stage_dir.mkdir(parents=True)
    return True


def finish_stage(stage_dir: Path, config: dict[str, Any], metrics: dict[str, Any],
                 before_done: Callable[[Path], None] | None = None) -> None:
    """Write the resolved config and metrics, then ``before_done(stage_dir)`` (the manifest), the done-marker last."""
    atomic_write_text(stage_dir / "config.yaml", yaml.safe_dump(_clean(config), sort_keys=False))
    atomic_write_json(stage_dir / "metrics.json", metrics)
    if before_done is not None:
        before_done(stage_dir)
    atomic_write_text(stage_dir / "DONE", "done\n")


def require_done(stage_dir: Path, stage: str) -> None:
    """Fail with a clear message if an earlier stage a stage reads from has not finished."""
    if not is_done(stage_dir):
        raise FileNotFoundError(f"{stage_dir}: stage '{stage}' has not finished; run it first")


def seed_dir(out: Path, k: int) -> Path:
    """Draw K's directory of a run with draws: ``DIR/seed-K``."""
    return out / f"seed-{k}"


def seed_of(draw_dir: Path) -> int:
    """K of a draw's directory ``DIR/seed-K``."""
    return int(draw_dir.name.removeprefix("seed-"))


def found_seed_dirs(out: Path, holding: str = "") -> list[Path]:
    """The draws' directories present under ``out`` (those with ``holding`` inside, where given), in order of K
    (``seed-10`` after ``seed-9``)."""
    found = [d for d in out.glob("seed-*") if d.is_dir() and d.name.removeprefix("seed-").isdigit()]
    return sorted((d for d in found if not holding or (d / holding).exists()), key=seed_of)
