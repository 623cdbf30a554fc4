"""The thread governor of ``threads: 0``: fewer torch threads while other processes load the cores."""

import pytest
import torch

from pipeline.runtime import threads


class FakeClock:
    """/proc/stat busy seconds, this process's CPU seconds and the wall clock, advanced by hand."""

    def __init__(self, monkeypatch) -> None:
        self.busy, self.own, self.now = 100.0, 10.0, 1000.0
        monkeypatch.setattr(threads, "_busy_seconds", lambda: self.busy)
        monkeypatch.setattr(threads.time, "process_time", lambda: self.own)
        monkeypatch.setattr(threads.time, "monotonic", lambda: self.now)
        monkeypatch.setattr(threads, "usable_cores", lambda: 2)

    def advance(self, wall: float, own_cores: float, other_cores: float) -> None:
        self.now += wall
        self.own += own_cores * wall
        self.busy += (own_cores + other_cores) * wall


def test_others_load_excludes_this_process(monkeypatch):
    clock = FakeClock(monkeypatch)
    gov = threads.Governor(2)
    clock.advance(2.0, own_cores=1.5, other_cores=0.5)
    assert abs(gov.others_load() - 0.5) < 1e-9
    clock.advance(0.1, 1.0, 1.0)
    assert gov.others_load() is None  # too soon after the last reading


def test_threads_for_load():
    gov = threads.Governor(2)
    cores = threads.usable_cores()
    assert gov.threads_for(0.0) == min(2, cores)
    assert gov.threads_for(0.5) == min(2, cores)  # background noise is not a busy core
    assert gov.threads_for(1.3) == max(1, min(2, cores - 1))
    assert gov.threads_for(5.0) == 1  # never below one thread
    assert threads.Governor(1).threads_for(0.0) == 1  # never above the base (e.g. cores / local processes)


def test_optimizer_steps_adapt_threads_to_the_load(monkeypatch):
    clock = FakeClock(monkeypatch)
    before = torch.get_num_threads()
    threads.pin(before)  # no governor left from another test
    try:
        gov = threads.govern(2)
        p = torch.nn.Parameter(torch.ones(3))
        opt = torch.optim.SGD([p], lr=0.1)

        def step() -> None:
            opt.zero_grad()
            (p ** 2).sum().backward()
            opt.step()

        clock.advance(1.5, own_cores=2.0, other_cores=0.0)
        step()
        assert torch.get_num_threads() == 2 and gov.changes == []
        clock.advance(1.5, own_cores=0.8, other_cores=1.2)  # another job starts
        step()
        assert torch.get_num_threads() == 1
        assert gov.changes[-1]["threads"] == 1 and gov.changes[-1]["others_load"] == 1.2
        clock.advance(0.5, own_cores=1.0, other_cores=0.0)
        step()
        assert torch.get_num_threads() == 1  # not re-read within RECHECK_S
        clock.advance(1.5, own_cores=1.0, other_cores=0.0)  # it ends
        step()
        assert torch.get_num_threads() == 2 and len(gov.changes) == 2
        clock.advance(1.5, own_cores=0.8, other_cores=1.2)
        step()
        assert torch.get_num_threads() == 1
        assert threads.govern(2) is gov and gov.mark == 3  # the next stage keeps it, and its thread count
        assert torch.get_num_threads() == 1
        threads.pin(1)
        clock.advance(2.0, own_cores=1.0, other_cores=0.0)
        step()
        assert torch.get_num_threads() == 1  # pinned: no adaptation
    finally:
        threads.pin(before)


def test_configure_openmp_respects_the_users_choice(monkeypatch):
    monkeypatch.setenv("OMP_WAIT_POLICY", "PASSIVE")
    monkeypatch.delenv("GOMP_SPINCOUNT", raising=False)
    threads.configure_openmp()
    assert "GOMP_SPINCOUNT" not in threads.os.environ
    monkeypatch.delenv("OMP_WAIT_POLICY")
    threads.configure_openmp()
    assert threads.os.environ["GOMP_SPINCOUNT"] == threads.SPIN_COUNT


def test_machine_probe_reads_positive_times():
    p = threads.machine_probe()
    assert p["python_loop_ms"] > 0 and p["small_matmul_us"] > 0
    assert p["torch_threads"] == torch.get_num_threads()


def test_stolen_share_is_steal_over_all_time_between_readings():
    before = [10.0, 0.0, 2.0, 5.0, 0.0, 0.0, 0.0, 1.0]
    after = [13.0, 0.0, 3.0, 7.0, 0.0, 0.0, 0.0, 3.0]  # 8 s elapsed over the cores, 2 of them stolen
    assert threads.stolen_share(before, after) == 0.25
    assert threads.stolen_share(before, before) is None
    assert threads.stolen_share(None, after) is None and threads.stolen_share(before, None) is None


def test_cpu_times_reads_eight_growing_fields(monkeypatch):
    first = threads.cpu_times()
    if first is None:
        pytest.skip("no /proc/stat on this system")
    sum(range(2_000_000))
    second = threads.cpu_times()
    assert len(first) == len(second) == 8 and all(x >= 0 for x in first)
    assert all(b >= a for a, b in zip(first, second)) and sum(second) > sum(first)
    monkeypatch.setattr(threads, "cpu_times", lambda: [3.0, 1.0, 2.0, 50.0, 4.0, 0.5, 0.5, 6.0])
    assert threads._busy_seconds() == 7.0  # user, nice, system, irq, softirq: no idle, iowait or steal


def test_a_run_notes_the_machine_speed_at_each_stage(smoke_run):
    """threads.json holds a machine reading for every stage the run executed, next to timings.json's wall times."""
    import json

    probes = json.loads((smoke_run / "threads.json").read_text())["probes"]
    timings = json.loads((smoke_run / "timings.json").read_text())
    assert set(probes) == set(timings)
    assert all(p["python_loop_ms"] > 0 and p["small_matmul_us"] > 0 for p in probes.values())
    stolen = json.loads((smoke_run / "threads.json").read_text())["stolen"]
    assert set(stolen) == set(timings)
    assert all(v is None or 0.0 <= v <= 1.0 for v in stolen.values())
