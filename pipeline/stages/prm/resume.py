"""The prm stage's resumable parts: its pools and each replicate seed's results, kept beside the stage directory.

The runner removes a stage directory whose config changed (``prm.seeds`` among it) or that a killed or failed run
left behind, so what a run may reuse lives in ``DIR/prm_cache/<key>/``, ``key`` the digest of everything that
determines the pools and the replicates except which seeds are replicated: the stage's config without ``seeds``,
the run's seed and world config, the output digests of the stages it reads (their manifests) and the source of
``pipeline.stages.prm``. Under it, ``pools.pkl`` (the solutions, their likelihoods and the parts' wall times) and
``seed-K-<digest>/`` per replicate (its model directories as ``DIR/prm/seed-K/``, ``replicate.pkl``: what
``stage.replicate`` returned, and its wall time), ``digest`` adding the seed, whether it was the first (the
first trains the extras and searches the no-feature learning rate) and the learning rate it was handed. Each is
written under a temporary name and renamed into place, so a killed run leaves no half entry.

The frozen reference's per-row log-likelihoods (``models.SegmentLikelihood``'s cache) go with each part: the rows
it computed (``ref_rows.pkl``) are restored with it, so a later seed reads the same cached rows as in one
uninterrupted run (a row recomputed in another batch can differ in the last bits).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import pickle
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline.runtime.config_io import to_dict
from pipeline.runtime.context import RunContext
from pipeline.runtime.rundir import atomic_write_bytes, read_json
from pipeline.stages.prm.models import SegmentLikelihood
from pipeline.stages.prm.prm_config import Config

CACHE_DIR = "prm_cache"  # under the run directory, beside the stage's own
RowKey = tuple[str, bytes]


def source_digest() -> str:
    """sha256 of the prm stage's source files (a code change makes the cached parts unusable)."""
    h = hashlib.sha256()
    for f in sorted(Path(__file__).parent.glob("*.py")):
        h.update(f.name.encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


def stage_key(cfg: Config, ctx: RunContext, reads: tuple[str, ...]) -> str:
    """The digest of what determines the pools and every replicate but the list of seeds (module docstring)."""
    section = {k: v for k, v in to_dict(cfg).items() if k != "seeds"}
    digests = {}
    for need in reads:
        f = ctx.out / need / "manifest.json"
        digests[need] = read_json(f)["outputs"]["digest"] if f.is_file() else None
    blob = {"prm": section, "seed": ctx.seed, "world": to_dict(ctx.world), "reads": digests, "source": source_digest()}
    return hashlib.sha256(json.dumps(blob, sort_keys=True, default=str).encode()).hexdigest()[:20]


def _ref_rows() -> dict[RowKey, torch.Tensor]:
    return SegmentLikelihood._cache


def _rows_since(before: set[RowKey]) -> dict[RowKey, np.ndarray]:
    return {k: v.numpy() for k, v in _ref_rows().items() if k not in before}


def _restore_rows(path: Path) -> None:
    if path.is_file():
        rows = pickle.loads(path.read_bytes())
        _ref_rows().update({k: torch.from_numpy(np.array(v)) for k, v in rows.items()})


@dataclasses.dataclass
class ResumeCache:
    """The cached parts of one prm stage (``root``: ``DIR/prm_cache/<key>``); ``hits`` names the parts read back."""

    root: Path
    hits: list[str] = dataclasses.field(default_factory=list)

    @classmethod
    def for_stage(cls, cfg: Config, ctx: RunContext, reads: tuple[str, ...]) -> ResumeCache:
        return cls(ctx.out / CACHE_DIR / stage_key(cfg, ctx, reads))

    def pools(self, compute: Callable[[], tuple[Any, dict[str, float]]]) -> tuple[Any, dict[str, float]]:
        """(pools, the wall time of each part when computed): read back, or ``compute()`` and kept."""
        f = self.root / "pools.pkl"
        if f.is_file():
            data, timings = pickle.loads(f.read_bytes())
            _restore_rows(self.root / "ref_rows.pkl")
            self.hits.append("pools")
            return data, timings
        before = set(_ref_rows())
        data, timings = compute()
        self.root.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(self.root / "ref_rows.pkl", pickle.dumps(_rows_since(before)))
        atomic_write_bytes(f, pickle.dumps((data, timings)))  # last: its presence says the part is whole
        return data, timings

    def replicate(
        self, seed: int, first: bool, lr: float | None, dest: Path, compute: Callable[[], tuple[Any, ...]]
    ) -> tuple[tuple[Any, ...], float]:
        """(what ``compute()`` returns, its wall time when computed) for replicate ``seed``, whose outputs are
        ``dest`` (``DIR/prm/seed-K``): read back with ``dest`` copied from the cache, or computed and kept."""
        tag = hashlib.sha256(json.dumps([seed, first, lr]).encode()).hexdigest()[:12]
        entry = self.root / f"seed-{seed}-{tag}"
        if (entry / "replicate.pkl").is_file():
            shutil.rmtree(dest, ignore_errors=True)
            shutil.copytree(entry / "outputs", dest)
            _restore_rows(entry / "ref_rows.pkl")
            rep, seconds = pickle.loads((entry / "replicate.pkl").read_bytes())
            self.hits.append(f"seed-{seed}")
            return rep, seconds
        before, t0 = set(_ref_rows()), time.perf_counter()
        rep = compute()
        seconds = round(time.perf_counter() - t0, 1)
        tmp = entry.with_name(f"{entry.name}.tmp-{os.getpid()}")
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.copytree(dest, tmp / "outputs")
        (tmp / "ref_rows.pkl").write_bytes(pickle.dumps(_rows_since(before)))
        (tmp / "replicate.pkl").write_bytes(pickle.dumps((rep, seconds)))
        shutil.rmtree(entry, ignore_errors=True)
        os.replace(tmp, entry)
        return rep, seconds
