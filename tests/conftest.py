"""Shared test set-up: headless rendering, one thread, small shared fixtures."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
# scripts run as subprocesses import this checkout's curio (not another one installed in the venv)
_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (_ROOT, os.environ.get("PYTHONPATH")) if p)

import pytest  # noqa: E402
import torch  # noqa: E402
from hypothesis import settings  # noqa: E402

torch.set_num_threads(1)

# Every example Hypothesis draws comes from a seed (a hash of the test): the same examples on every run, no
# example database. Deadlines and example counts stay Hypothesis' defaults unless a test's @settings says otherwise.
settings.register_profile("curio", derandomize=True)
settings.load_profile("curio")


def pytest_collection_modifyitems(config, items):
    """Tests marked ``gpu`` skip where no CUDA device is present."""
    if torch.cuda.is_available():
        return
    skip = pytest.mark.skip(reason="no CUDA device here")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def push_env():
    """One TorchRL push environment shared by the tests that only roll it out."""
    from curio.envs import make_push_env

    return make_push_env()


@pytest.fixture(scope="session")
def ray_cluster():
    """A real two-node Ray cluster on 127.0.0.1 for the whole session (tests/_ray_cluster.py); skips without Ray."""
    from _ray_cluster import start_cluster

    yield from start_cluster()
