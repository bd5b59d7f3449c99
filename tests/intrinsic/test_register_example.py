"""A chooser registered from outside the package runs through the registry (examples/register_chooser.py)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_a_chooser_registered_from_a_users_module_runs_by_its_spec(tmp_path: Path) -> None:
    pytest.importorskip("sklearn")  # the example also runs alp_gmm
    script = tmp_path / "my_chooser.py"  # outside the package: a user's own folder
    shutil.copy(ROOT / "examples" / "register_chooser.py", script)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, str(script), "--pushes", "8"], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    far = re.search(r"farthest\(candidates=50\): 8 pushes from (\d+) start positions", out.stdout)
    alp = re.search(r"alp_gmm\(warmup=4, fit_every=4\): 8 pushes from (\d+) start positions", out.stdout)
    assert far and alp, out.stdout
    # farthest first covers the space: 8 pushes from at least 6 of the 18 start positions
    assert int(far.group(1)) >= 6
    assert "LazyTensorStorage" not in out.stdout + out.stderr
