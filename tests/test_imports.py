"""Lean imports and no import-time side effects (each in a fresh interpreter)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(code: str, env: dict | None = None) -> dict:
    base = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    base["PYTHONPATH"] = str(ROOT)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                         env={**base, **(env or {})}, timeout=300)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_intrinsic_and_iac_load_no_physics_engine():
    got = _run(
        "import sys, json, torch\n"
        "import curio.intrinsic\n"
        "from curio.intrinsic import IAC\n"
        "iac = IAC(torch.zeros(2), torch.ones(2), kappa=4, tau=2, theta=2, seed=0)\n"
        "for _ in range(12):\n"
        "    c = iac.sample(); iac.update(c, c[None], float(c.sum()))\n"
        "print(json.dumps({'regions': len(iac.regions), 'mods': [m for m in ('mujoco', 'dm_control', 'curio.envs', 'torchrl.envs') if m in sys.modules]}))"
    )
    assert got == {"regions": 4, "mods": []}


def test_region_learner_and_world_models_load_no_push_code():
    got = _run(
        "import sys, json\n"
        "import curio.world_models\n"
        "wm = [m for m in ('mujoco', 'dm_control', 'curio.envs') if m in sys.modules]\n"
        "from curio.intrinsic import RegionLearner, CuriosityPolicy, PredictionErrorReward\n"
        "print(json.dumps({'wm': wm, 'intrinsic': [m for m in ('dm_control', 'curio.envs', 'curio.experiments') if m in sys.modules]}))"
    )
    assert got == {"wm": [], "intrinsic": []}


def test_importing_curio_changes_no_environment_variable():
    # MUJOCO_GL unset (as _run arranges): curio.envs must not set it for the whole process
    got = _run(
        "import os, json\n"
        "import torch, tensordict, torchrl.envs, torchrl.collectors, torchrl.data, dm_control.suite, matplotlib.figure\n"
        "before = dict(os.environ)  # after the dependencies, which set a few of their own (LAZY_LEGACY_OP, ...)\n"
        "import curio, curio.envs, curio.world_models, curio.intrinsic, curio.experiments\n"
        "after = dict(os.environ)\n"
        "print(json.dumps({'changed': sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))}))"
    )
    assert got == {"changed": []}


def test_curio_logs_through_its_own_logger_with_a_null_handler():
    got = _run(
        "import logging, json\n"
        "import curio\n"
        "log = logging.getLogger('curio')\n"
        "print(json.dumps({'handlers': [type(h).__name__ for h in log.handlers], 'root': len(logging.getLogger().handlers)}))"
    )
    assert got == {"handlers": ["NullHandler"], "root": 0}
