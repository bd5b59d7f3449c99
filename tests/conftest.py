"""Shared test set-up: headless rendering, one thread, small shared fixtures."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)


@pytest.fixture(scope="session")
def push_env():
    """One TorchRL push environment shared by the tests that only roll it out."""
    from curio.envs import make_push_env

    return make_push_env()
