"""Library calls leave the caller's global state alone; scripts are quiet unless -v (fresh interpreters)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(code: str) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MUJOCO_GL": "egl"}
    env.pop("MPLBACKEND", None)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_collecting_pushes_in_this_process_keeps_the_callers_thread_count():
    got = _run(
        "import json, torch\n"
        "from curio.envs import collect_pushes\n"
        "torch.set_num_threads(2)\n"
        "data = collect_pushes([17], [90.0], num_workers=1)\n"
        "print(json.dumps({'threads': torch.get_num_threads(), 'n': int(data.batch_size[0])}))"
    )
    assert got == {"threads": 2, "n": 1}


def test_run_loop_restores_the_thread_count_even_when_it_fails():
    got = _run(
        "import json, torch\n"
        "from curio.experiments import run_loop\n"
        "from curio._threads import torch_threads\n"
        "torch.set_num_threads(2)\n"
        "try:\n"
        "    run_loop(None, None, 'active', 0, '/nonexistent')\n"
        "except TypeError as e:\n"
        "    err = str(e)\n"
        "print(json.dumps({'threads': torch.get_num_threads(), 'err': 'LSTMWorldModel' in err}))"
    )
    assert got == {"threads": 2, "err": True}


def test_figures_use_no_pyplot_and_leave_the_backend_alone(tmp_path):
    got = _run(
        "import json, sys, matplotlib\n"
        "matplotlib.use('svg')\n"
        "from curio.experiments import plot_sse_vs_size, plot_partition\n"
        "s = {'sizes': {'10': {'mean_sse': 0.5, 'std_sse': 0.1, 'folds': [0.4, 0.6]}}}\n"
        f"p = plot_sse_vs_size(s, {str(tmp_path / 'a.png')!r})\n"
        "h = [{'position': 1 + i % 18, 'theta_deg': 60.0 + i} for i in range(40)]\n"
        f"q = plot_partition({{'active': (h, [i % 25 for i in range(40)])}}, {str(tmp_path / 'b.png')!r})\n"
        "print(json.dumps({'backend': matplotlib.get_backend(), 'pyplot': 'matplotlib.pyplot' in sys.modules,"
        " 'png': [open(x, 'rb').read(4) == b'\\x89PNG' for x in (p, q)]}))"
    )
    assert got == {"backend": "svg", "pyplot": False, "png": [True, True]}


def test_scripts_are_quiet_by_default_and_verbose_with_v():
    code = (
        "import json, logging, os, dataclasses\n"
        "from curio._cli import parse_config\n"
        "@dataclasses.dataclass\n"
        "class C:\n"
        "    n: int = 1\n"
        "levels = []\n"
        "for argv in ([], ['-v']):\n"
        "    c = parse_config(C, argv)\n"
        "    levels.append([logging.getLogger('torchrl').level, os.environ['RL_LOGGING_LEVEL'],"
        " logging.getLogger('curio').isEnabledFor(logging.INFO)])\n"
        "from torchrl.data import LazyTensorStorage, ReplayBuffer\n"
        "print(json.dumps(levels))"
    )
    assert _run(code) == [[logging_warning := 30, "WARNING", False], [20, "INFO", True]]
    del logging_warning
