"""scripts/render_polyflaps.py: a grid of sampled polyflaps, a row per family, as a subprocess with tiny settings."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from curio.envs import FAMILIES

REPO = Path(__file__).resolve().parents[2]


def test_render_polyflaps_script(tmp_path, script_main):
    cmd = [sys.executable, str(REPO / "scripts" / "render_polyflaps.py"), "--per-family", "2", "--width", "48",
           "--height", "36", "--out", str(tmp_path), "--no-progress"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["polyflaps.png"]
    picture = np.asarray(Image.open(tmp_path / "polyflaps.png").convert("RGB"))
    # 2 pictures of 48 px per row; a row per family of 36 px plus its title's 30 (figure inches at 100 dpi)
    assert picture.shape == (len(FAMILIES) * 66, 96, 3)
    with pytest.raises(SystemExit, match="per.family"):  # in this process: refused before any work
        script_main("render_polyflaps")(["--per-family", "0", "--out", str(tmp_path / "bad")])
    assert not (tmp_path / "bad").exists()
