"""Fixtures of the script tests."""

from __future__ import annotations

import importlib.util
import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).resolve().parents[2] / "scripts"


@pytest.fixture
def script_main() -> Iterator[Callable[[str], Callable]]:
    """``script_main("sweep")`` is scripts/sweep.py's ``main``, imported into this process.

    For the refusals: each is refused before any work, so a subprocess would only add an interpreter's start.
    The smoke runs themselves stay subprocesses. A script that sets an environment variable when imported
    (``MUJOCO_GL``) leaves this process's environment as it found it.
    """
    environ = dict(os.environ)

    def load(name: str) -> Callable:
        module_name = f"_curio_script_{name}"
        if module_name not in sys.modules:
            spec = importlib.util.spec_from_file_location(module_name, SCRIPTS / f"{name}.py")
            module = importlib.util.module_from_spec(spec)
            sys.modules[module_name] = module  # dataclasses look their module up
            spec.loader.exec_module(module)
        return sys.modules[module_name].main

    yield load
    os.environ.clear()
    os.environ.update(environ)
