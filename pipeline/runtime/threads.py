"""Torch threads that fit the machine: every usable core when the others are idle, fewer beside other jobs.

Measured on the 2-core development machine (a PPO minibatch update of the micro policy and value models):

* idle, 2 threads whose OpenMP workers spin while they wait: 70 ms; 1 thread: 122 ms;
* idle, 2 threads with ``OMP_WAIT_POLICY=PASSIVE`` (workers sleep at once): 134 ms, no faster than 1 thread,
  because waking a sleeping worker costs more than these tiny ops;
* beside a 2-thread torch job: 2 threads 160-650 ms (every parallel region waits for whichever of our
  threads the scheduler parked), 1 thread 117-133 ms.

So OpenMP spins briefly (``GOMP_SPINCOUNT``, bounded: an unbounded spin took the CPU from the neighbour, 9-15x
slowdowns) and ``threads: 0`` re-reads the load at most every second, after optimizer steps (a global
hook) and before sampling: the cores other processes keep busy are taken off this process's thread count, and
given back when they go idle.
A run beside another job may therefore use other thread counts, and so other float rounding, than a run
alone; ``threads: N`` pins the count.
"""

from __future__ import annotations

import os
import time
from typing import Any

SPIN_COUNT = "10000"  # OpenMP spin iterations before a waiting worker sleeps (~tens of microseconds)
RECHECK_S = 1.0  # seconds between load readings
BUSY_CORE = 0.75  # another process's load that counts as a whole busy core


def machine_probe() -> dict[str, float]:
    """How fast this machine runs, right now, what tiny models spend their time on: milliseconds for a pure-Python
    loop of a million additions, and microseconds for a (32, 128) x (128, 384) matmul (a decode step's shape) at
    torch's current thread count; best of 5 repeats each, about 0.1 s in all. Wall times measured on different
    days, or beside different neighbours, are comparable only next to such a reading."""
    import torch

    def best(f: Any, n: int) -> float:
        times = []
        for _ in range(5):
            t = time.perf_counter()
            for _ in range(n):
                f()
            times.append((time.perf_counter() - t) / n)
        return min(times)

    g = torch.Generator().manual_seed(0)  # the global RNG stays untouched: stages draw from it
    x, w = torch.randn(32, 128, generator=g), torch.randn(128, 384, generator=g)
    torch.mm(x, w)  # warm-up
    return {"python_loop_ms": round(best(lambda: sum(range(200_000)), 1) * 5e3, 2),  # per million, timed on 200k
            "small_matmul_us": round(best(lambda: torch.mm(x, w), 200) * 1e6, 2),
            "torch_threads": torch.get_num_threads()}


def configure_openmp() -> None:
    """Bounded spinning for OpenMP workers, unless the user chose a policy. Must run before torch loads."""
    if "OMP_WAIT_POLICY" not in os.environ and "GOMP_SPINCOUNT" not in os.environ:
        os.environ["GOMP_SPINCOUNT"] = SPIN_COUNT


def usable_cores() -> int:
    """Cores this process may run on (``os.sched_getaffinity``)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def cpu_times() -> list[float] | None:
    """Seconds since boot summed over the cores this process may use, per ``/proc/stat`` field: user, nice,
    system, idle, iowait, irq, softirq, steal (per-core lines: the other cores of a large machine are not our
    neighbours' load); None where unreadable (not Linux)."""
    mine = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    total = [0.0] * 8
    try:
        with open("/proc/stat") as f:
            for line in f:
                name, *values = line.split()
                if not (name.startswith("cpu") and name[3:].isdigit()):
                    continue
                if mine is not None and int(name[3:]) not in mine:
                    continue
                for i, x in enumerate(values[:8]):
                    total[i] += float(x)
    except (OSError, ValueError, IndexError):
        return None
    return [x / os.sysconf("SC_CLK_TCK") for x in total]


def stolen_share(before: list[float] | None, after: list[float] | None) -> float | None:
    """Share of the usable cores' time between two ``cpu_times`` readings that the hypervisor gave to other
    virtual machines (``steal``): on a shared cloud host, one cause of a slow run that no process here shows."""
    if before is None or after is None:
        return None
    elapsed = sum(after) - sum(before)
    return round((after[7] - before[7]) / elapsed, 3) if elapsed > 0 else None


def _busy_seconds() -> float | None:
    """CPU seconds the usable cores spent running processes of this machine since boot (``cpu_times``: user,
    nice, system, irq, softirq). Steal is left out: it is no process here that fewer threads would make room for.
    Counted as load, it moved a run alone between 1 and 2 threads 142 times in one stage (the 2-core development
    machine, 27% of its time stolen: 0.75-1.2 cores of "other load" read at 2 threads, mostly 0.1-0.3 right
    after the drop to 1), and float rounding with the count."""
    t = cpu_times()
    return None if t is None else t[0] + t[1] + t[2] + t[5] + t[6]


class Governor:
    """Keeps torch's thread count at ``base`` minus the cores other processes keep busy (at least 1)."""

    def __init__(self, base: int) -> None:
        self.base = base
        self.changes: list[dict[str, Any]] = []  # every change: wall time since start, others' load, threads
        self.mark = 0  # index in ``changes`` where the current stage began
        self._t0 = self._last_t = time.monotonic()
        self._last_busy, self._last_self = _busy_seconds(), time.process_time()

    def others_load(self) -> float | None:
        """Cores busy with other processes since the last reading (None: unreadable or too soon)."""
        now, busy, own = time.monotonic(), _busy_seconds(), time.process_time()
        if busy is None or self._last_busy is None or now - self._last_t < 0.2:
            return None
        load = max(0.0, (busy - self._last_busy) - (own - self._last_self)) / (now - self._last_t)
        self._last_t, self._last_busy, self._last_self = now, busy, own
        return load

    def threads_for(self, load: float) -> int:
        """Thread count beside ``load`` cores of other work."""
        busy = int(load / BUSY_CORE) if load >= BUSY_CORE else 0
        return max(1, min(self.base, usable_cores() - busy))

    def check(self) -> None:
        """Re-read the load at most every ``RECHECK_S`` seconds and set torch's threads to fit."""
        if time.monotonic() - self._last_t < RECHECK_S:
            return
        load = self.others_load()
        if load is None:
            return
        import torch

        n = self.threads_for(load)
        if n != torch.get_num_threads():
            torch.set_num_threads(n)
            self.changes.append({"t_s": round(time.monotonic() - self._t0, 1), "others_load": round(load, 2),
                                 "threads": n})


_governor: Governor | None = None
_hook: Any = None


def govern(base: int) -> Governor:
    """Adapt torch's threads to the load from now on (checked after optimizer steps and before sampling);
    returns the governor. The governor of an earlier stage with the same base is kept, with its thread count:
    a neighbour found then is likely still there."""
    global _governor, _hook
    import torch
    from torch.optim.optimizer import register_optimizer_step_post_hook

    if _governor is None or _governor.base != base:
        _governor = Governor(base)
        torch.set_num_threads(base)
    _governor.mark = len(_governor.changes)
    if _hook is None:
        _hook = register_optimizer_step_post_hook(lambda *_: _governor and _governor.check())
    return _governor


def pin(n: int) -> None:
    """A fixed thread count: no adaptation."""
    global _governor
    import torch

    _governor = None
    torch.set_num_threads(n)


def governor() -> Governor | None:
    """The active governor (``threads: 0``), if any."""
    return _governor
