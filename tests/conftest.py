"""Tests run offline, single-threaded and seeded."""

import os

os.environ["HF_HUB_OFFLINE"] = "1"
os.environ["TRL_EXPERIMENTAL_SILENCE"] = "1"
os.environ["TOKENIZERS_PARALLELISM"] = "false"
os.environ.setdefault("MPLBACKEND", "Agg")

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)

# In-process runs (``threads: 0``) take one core, not all of them, under pytest-xdist or not: a fixed thread count,
# so that workers neither slow each other down nor change each other's float rounding, and so that a run's
# summary does not depend on how many workers ran it (the restart test compares an in-process run with one whose
# DPO runs go to two worker processes of one thread each).
from pipeline.runtime import threads as _threads  # noqa: E402

_threads.usable_cores = lambda: 1


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist (``--dist loadgroup``): the tests of one file share a worker, and every file with a test
    of the session's smoke run shares one, so that no module or session fixture is built twice."""
    smoke_files = {item.nodeid.split("::")[0] for item in items if "smoke_run" in item.fixturenames}
    for item in items:
        file = item.nodeid.split("::")[0]
        item.add_marker(pytest.mark.xdist_group("smoke_run" if file in smoke_files else file))


@pytest.fixture(scope="session")
def world():
    from pipeline.world import load_world_data

    return load_world_data()


@pytest.fixture(scope="session")
def tokenizer(world):
    from pipeline.modeling import build_tokenizer

    return build_tokenizer(world.vocabulary())


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory):
    """One in-process run of configs/smoke.yaml, shared by the end-to-end tests."""
    from pipeline.cli import main

    out = tmp_path_factory.mktemp("smoke")
    assert main(["run", "--config", "configs/smoke.yaml", "--out", str(out)]) == 0
    return out
