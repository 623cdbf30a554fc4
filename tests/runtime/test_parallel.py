"""pipeline.runtime.parallel.plan: how many worker processes a stage's runs get, and how many threads each."""

import subprocess
import sys
import time

import pytest

from pipeline.runtime.config_io import ConfigError
from pipeline.runtime.parallel import plan


def test_one_worker_per_run_at_most_one_per_thread():
    assert plan(2, 2, 0, False) == (2, 1)  # the main job's two PPO runs on 2 cores: a core each
    assert plan(2, 8, 0, False) == (2, 4)
    assert plan(5, 2, 0, False) == (2, 1)
    assert plan(3, 8, 0, False) == (3, 2)


def test_in_turn_here_with_every_thread():
    assert plan(1, 2, 0, False) == (1, 2)  # one run
    assert plan(2, 1, 0, False) == (1, 1)  # one thread
    assert plan(2, 2, 1, False) == (1, 2)  # parallel_runs: 1
    assert plan(2, 2, 0, True) == (1, 2)  # a distributed launch or a GPU


def test_parallel_runs_caps_the_workers_or_asks_for_more():
    assert plan(4, 8, 2, False) == (2, 4)
    assert plan(2, 1, 2, False) == (2, 1)  # asked for: two processes share the one thread's core


def test_parallel_runs_is_validated_with_its_name():
    from pipeline.run import RunConfig, load_config

    with pytest.raises(ValueError, match="parallel_runs must be >= 0"):
        RunConfig(parallel_runs=-1)
    with pytest.raises(ConfigError, match="parallel_runs"):
        load_config("configs/smoke.yaml", ["parallel_runs=-2"])


PARENT = """
import sys, time
from pipeline.runtime import parallel
pool = parallel._workers(2, 1)
futures = [pool.submit(time.sleep, 600) for _ in range(2)]
while len(pool._processes) < 2:
    time.sleep(0.05)
print(*pool._processes, flush=True)
time.sleep(600)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_workers_die_with_a_parent_killed_mid_run():
    """A parent killed by SIGKILL (no atexit, no shutdown) leaves no worker computing on."""
    parent = subprocess.Popen([sys.executable, "-c", PARENT], stdout=subprocess.PIPE, text=True)
    try:
        pids = [int(x) for x in parent.stdout.readline().split()]
        assert len(pids) == 2
        time.sleep(1.0)  # the workers are past their initializer and inside the task
        parent.kill()
        parent.wait(10)
        deadline = time.time() + 20
        while time.time() < deadline and any(_alive(p) for p in pids):
            time.sleep(0.1)
        assert not any(_alive(p) for p in pids)
    finally:
        parent.kill()


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ")[-1][0] != "Z"
    except FileNotFoundError:
        return False
