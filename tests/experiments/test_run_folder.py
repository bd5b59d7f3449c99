"""A curiosity run's files are its own: foreign or planted files are refused, never run or reused."""

from __future__ import annotations

import dataclasses
import os
import pickle

import pytest
import torch

from curio.envs import collect_dataset, collect_pushes
from curio.experiments import CuriosityConfig, run_loop
from curio.experiments import load_config, run_curiosity_experiment
from curio.experiments._curiosity import _dataset
from curio.world_models import LSTMWorldModel


@pytest.fixture(scope="module")
def model():
    pushes = collect_pushes([2, 17], [90.0, 70.0], num_workers=1, progress=False)
    m = LSTMWorldModel(generator=torch.Generator().manual_seed(0))
    m.fit_normalization(pushes)
    return m


def _cfg(tmp_path, **kw) -> CuriosityConfig:
    base = dict(out=str(tmp_path), iterations=3, checkpoint_every=1, kappa=3, updates_per_push=1, batch_size=2,
                n_candidates=20, consolidate_epochs=0, progress=False)
    return CuriosityConfig(**{**base, **kw})


class _Payload:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_planted_pickle_in_a_loop_folder_is_refused_and_never_runs(model, tmp_path):
    marker = tmp_path / "MARKER"
    cfg = _cfg(tmp_path)
    for name in ("result.pt", "checkpoint.pt"):
        folder = tmp_path / name
        folder.mkdir()
        torch.save({"learner": _Payload(marker), "pushes": None}, folder / name)
        with pytest.raises(ValueError, match="not a curio tensor file"):
            run_loop(model, cfg, "active", 0, folder)
        (folder / name).write_bytes(pickle.dumps(_Payload(marker)))
        with pytest.raises(ValueError, match=name):
            run_loop(model, cfg, "active", 0, folder)
    assert not marker.exists()


def test_a_loop_state_of_another_run_method_or_seed_is_not_reused(model, tmp_path):
    cfg = _cfg(tmp_path)
    with pytest.raises(KeyboardInterrupt):
        run_loop(model, cfg, "active", 0, tmp_path / "loop", stop_after=2)
    assert (tmp_path / "loop" / "checkpoint.pt").exists()
    for args in ((cfg, "random", 0), (cfg, "active", 1), (dataclasses.replace(cfg, lr=0.5), "active", 0)):
        with pytest.raises(ValueError, match="another run"):
            run_loop(model, args[0], args[1], args[2], tmp_path / "loop")
    other = LSTMWorldModel(generator=torch.Generator().manual_seed(1))
    other.fit_normalization(collect_pushes([3], [80.0], num_workers=1, progress=False))
    with pytest.raises(ValueError, match="another run"):
        run_loop(other, cfg, "active", 0, tmp_path / "loop")
    res = run_loop(model, cfg, "active", 0, tmp_path / "loop")  # its own run resumes
    assert res["pushes"].batch_size[0] == 3


def test_a_foreign_dataset_in_the_run_folder_is_not_reused(tmp_path):
    collect_dataset(4, seed=7, out=tmp_path / "d0", num_workers=1, progress=False)
    with pytest.raises(ValueError, match="not this run's dataset"):
        _dataset(tmp_path / "d0", 4, 100, None, False, 1)
    assert _dataset(tmp_path / "d0", 4, 7, None, False, 1).batch_size == (4, 91)


def test_the_run_folder_is_checked_before_any_work(tmp_path):
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "precious").write_text("x")
    for overwrite in (False, True):
        with pytest.raises(FileExistsError, match="not a curiosity run folder"):
            run_curiosity_experiment(_cfg(foreign), overwrite=overwrite)
    assert sorted(p.name for p in foreign.iterdir()) == ["precious"]
    with pytest.raises(FileNotFoundError, match="config.json missing"):
        load_config(tmp_path / "none")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "config.json").write_text('{"seeds": 1}')
    with pytest.raises(ValueError, match="not the config of a curio curiosity run"):
        load_config(tmp_path / "bad")


@pytest.mark.parametrize("field, value", [("seeds", 0), ("epsilon", 2.0), ("kappa", 1), ("workers", 0), ("lr", float("nan")),
                                          ("d0_positions", (99,)), ("methods", ("greedy",)), ("replay_d0", "yes"),
                                          ("consolidate_holdout", 1.0), ("error_timing", "during")])
def test_every_setting_is_checked_and_named(tmp_path, field, value):
    with pytest.raises(ValueError, match=field):
        _cfg(tmp_path, **{field: value})
