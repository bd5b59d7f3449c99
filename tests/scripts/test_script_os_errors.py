"""Scripts end an unwritable output or a full disk with their one-line error, and the last good state stays."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from curio.envs import collect_dataset, load_dataset

REPO = Path(__file__).resolve().parents[2]


OUTPUTS = pytest.mark.parametrize("name, args", [
    ("collect_dataset", ["--n", "1", "--workers", "1", "--no-progress", "--no-render"]),
    ("curiosity_collect", ["--seeds", "1", "--d0-size", "4", "--iterations", "2", "--test-size", "2", "--workers", "1",
                           "--no-progress"]),
])


def _unwritable() -> Path:
    """A folder path no one may create, root included (chmod does not stop root; sysfs refuses new folders)."""
    path = Path("/sys/curio-unwritable")
    try:
        path.mkdir()
    except PermissionError:
        return path
    except OSError as e:
        pytest.skip(f"/sys refuses a new folder with {e!r}, not a PermissionError")
    path.rmdir()
    pytest.skip("/sys takes new folders here")


@OUTPUTS
def test_an_unwritable_output_is_a_one_line_error(script_main, name, args):
    out = _unwritable()
    with pytest.raises(SystemExit) as err:
        script_main(name)([*args, "--out", str(out / "run")])
    message = str(err.value.code)
    assert message.startswith(f"{name}.py: error: ") and "not permitted" in message and str(out) in message
    assert "\n" not in message


def test_a_full_disk_is_a_one_line_error_and_the_old_dataset_stays(tmp_path):
    # RLIMIT_FSIZE makes every write past 4 KiB fail with EFBIG, as a full disk fails writes with ENOSPC
    out = tmp_path / "ds"
    old = collect_dataset(2, seed=0, out=out, num_workers=1, progress=False)
    code = textwrap.dedent(f"""
        import resource, runpy, signal, sys
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))
        sys.argv = ["collect_dataset.py", "--n", "3", "--seed", "1", "--workers", "1", "--no-progress", "--no-render",
                    "--overwrite", "--out", {str(out)!r}]
        runpy.run_path({str(REPO / "scripts" / "collect_dataset.py")!r}, run_name="__main__")
    """)
    env = {**os.environ, "PYTHONPATH": str(REPO), "PYTHONDONTWRITEBYTECODE": "1"}
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env, check=False)
    assert p.returncode == 1 and "Traceback" not in p.stderr, p.stderr[-3000:]
    lines = p.stderr.strip().splitlines()
    assert "Traceback" not in p.stderr and lines[-1].startswith("collect_dataset.py: error: ") and "too large" in lines[-1]
    assert (load_dataset(out) == old).all()  # the dataset that was there, whole
    assert sorted(q.name for q in tmp_path.iterdir()) == ["ds"]  # no temporary folder left beside it
