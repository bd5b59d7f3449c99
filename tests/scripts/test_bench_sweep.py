"""scripts/bench_sweep.py as a subprocess, tiny: both engines run the loops and make the same pushes."""

from __future__ import annotations

import json
import os
import secrets
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

pytest.importorskip("ray")

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_bench_sweep_times_both_engines_on_the_same_loops(tmp_path):
    token = tmp_path / "token"
    token.write_text(secrets.token_hex(32))
    out = tmp_path / "bench.json"
    ray_tmp = tempfile.mkdtemp(prefix="curio-ray-", dir="/tmp")  # Ray's files (short: its socket paths are < 108 bytes)
    env = {**os.environ, "RAY_AUTH_TOKEN_PATH": str(token), "RAY_USAGE_STATS_ENABLED": "0", "RAY_TMPDIR": ray_tmp}
    try:
        proc = subprocess.run([sys.executable, str(REPO / "scripts" / "bench_sweep.py"), "--iterations", "2", "--seeds",
                               "1", "--d0-size", "8", "--offline-max-epochs", "1", "--consolidate-epochs", "1", "--workers", "2",
                               "--out", str(out)], capture_output=True, text=True, timeout=900, env=env, cwd=tmp_path)
    finally:
        shutil.rmtree(ray_tmp, ignore_errors=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(out.read_text())
    assert r["loops"] == 3 and r["same_pushes"] is True
    assert set(r["rows"]) == {"process pool", "local Ray"}
    assert r["ratio_ray_to_pool"] == pytest.approx(r["rows"]["local Ray"]["seconds"] / r["rows"]["process pool"]["seconds"])
    assert "Ray / pool:" in proc.stdout


def test_bench_sweep_refuses_bad_settings(script_main):
    with pytest.raises(SystemExit, match="--iterations must be an int >= 1, got 0"):
        script_main("bench_sweep")(["--iterations", "0"])
