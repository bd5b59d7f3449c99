"""The engines' contract without Ray: every job once, results by index, arguments checked."""

from __future__ import annotations

import pytest

from curio import LocalEngine, RayEngine, make_engine
from curio._engine import ray_available


def _square(x: int) -> int:
    return x * x


def test_local_engine_yields_every_job_once_by_index():
    items = [3, -1, 4, 1, -5]
    with make_engine("local", workers=2) as engine:
        assert engine.kind == "local" and engine.workers == 2
        out = list(engine.map_unordered(_square, items))
    assert sorted(i for i, _ in out) == list(range(len(items)))
    assert dict(out) == {i: x * x for i, x in enumerate(items)}


def test_make_engine_refuses_bad_input():
    with pytest.raises(ValueError, match="engine must be"):
        make_engine("slurm")
    with pytest.raises(ValueError, match="address"):
        make_engine("local", address="127.0.0.1:6379")
    with pytest.raises(ValueError, match="workers"):
        LocalEngine(workers=0)
    engine = LocalEngine(1)
    assert make_engine(engine) is engine


@pytest.mark.parametrize(
    "kwargs, match",
    [({"address": ""}, "address"), ({"num_cpus": 0}, "num_cpus"), ({"cpus_per_job": 0}, "cpus_per_job"),
     ({"max_retries": -1}, "max_retries")],
)
def test_ray_engine_checks_its_arguments_before_connecting(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RayEngine(**kwargs)


@pytest.mark.skipif(ray_available(), reason="Ray is installed")
def test_ray_engine_without_ray_says_how_to_install_it():
    with pytest.raises(ImportError, match=r"curio\[ray\]"):
        RayEngine()


def test_collect_pushes_on_the_local_engine_equals_this_process():
    import torch

    from curio.envs import collect_pushes, sample_commands

    positions, thetas = sample_commands(5, seed=21)
    here = collect_pushes(positions, thetas, num_workers=1, progress=False)
    pool = collect_pushes(positions, thetas, engine="local", num_workers=2, chunk_size=2, progress=False)
    assert pool.batch_size == here.batch_size == (5, 91)
    for key in here.keys(True, True):
        assert torch.equal(here.get(key), pool.get(key)), key
    with pytest.raises(ValueError, match="ray_address"):
        collect_pushes(positions, thetas, ray_address="127.0.0.1:1", progress=False)
    with pytest.raises(ValueError, match="chunk_size"):
        collect_pushes(positions, thetas, chunk_size=0, progress=False)
