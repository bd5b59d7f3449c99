"""A run folder is never followed outside itself: a symlink anywhere below it is refused on start, resume,
overwrite, reading a loop and pooling, before anything is read or written."""

from __future__ import annotations

import pytest

from curio.experiments._curiosity import (
    CuriosityConfig,
    _start_run_folder,
    load_config,
    load_loop_result,
)
from curio.experiments._pool import pooled_comparison


@pytest.fixture
def run(tmp_path):
    cfg = CuriosityConfig(out=str(tmp_path / "run"), seeds=1, progress=False)
    out = _start_run_folder(cfg, resume=False, overwrite=False)
    (out / "seed_0").mkdir()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "result.pt").write_bytes(b"another run's")
    (out / "seed_0" / "active").symlink_to(elsewhere)  # a loop's folder replaced by a link
    return cfg, out, elsewhere


def test_a_link_inside_a_run_folder_is_refused_everywhere(run):
    cfg, out, elsewhere = run
    calls = {
        "resume": lambda: _start_run_folder(cfg, resume=True, overwrite=False),
        "overwrite": lambda: _start_run_folder(cfg, resume=False, overwrite=True),
        "load_config": lambda: load_config(out),
        "load_loop_result": lambda: load_loop_result(out, "active", 0),
        "pooling": lambda: pooled_comparison([out], "active", "random"),
    }
    for name, call in calls.items():
        with pytest.raises(ValueError, match="'seed_0/active' is a symlink; curio never follows one") as err:
            call()
        assert str(out) in str(err.value), name
    assert [p.name for p in elsewhere.iterdir()] == ["result.pt"]
    assert (elsewhere / "result.pt").read_bytes() == b"another run's"
    assert (out / "seed_0" / "active").is_symlink()  # refused, not removed: the folder is the user's to mend


def test_a_run_folder_reached_through_a_link_is_the_caller_s_choice(tmp_path):
    cfg = CuriosityConfig(out=str(tmp_path / "run"), seeds=1, progress=False)
    _start_run_folder(cfg, resume=False, overwrite=False)
    alias = tmp_path / "alias"
    alias.symlink_to(tmp_path / "run")
    assert load_config(alias).seeds == 1


def test_a_loop_file_holding_a_nan_is_refused_naming_the_entry(tmp_path):
    import torch

    from curio._tensorfile import save_tensors
    from curio.experiments._loop import _RESULT_KIND, _read_loop_file

    cfg = CuriosityConfig(out=str(tmp_path / "run"), seeds=1, progress=False)
    path = save_tensors(tmp_path / "result.pt", {"owner": {}, "learner": {"models": {0: {"head.bias": torch.tensor(
        [0.1, float("nan")])}}}}, kind=_RESULT_KIND)
    with pytest.raises(ValueError, match=r"result.pt.*\['learner'\]\['models'\]\[0\]\['head.bias'\] holds NaN or inf"):
        _read_loop_file(path, _RESULT_KIND, {}, cfg)
