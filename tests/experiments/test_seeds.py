"""Every random stream of a curiosity run is derived from (seed, purpose, method): never from a run's shape."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

import curio
from curio.envs import load_dataset
from curio.experiments import ALL_METHODS, RUN_FORMAT, CuriosityConfig, load_config, load_loop_result, run_curiosity_experiment
from curio.experiments._seeds import PURPOSES, stream_seed
from curio.world_models import load_checkpoint

_PER_SEED = ("d0", "offline_init", "offline_split", "offline_fit")
_PER_LOOP = tuple(p for p in PURPOSES if p not in (*_PER_SEED, "heldout"))


def test_the_streams_of_a_ten_seed_run_with_every_method_are_pairwise_distinct():
    seeds = {(s, p, ""): stream_seed(s, p) for s in range(10) for p in _PER_SEED}
    seeds |= {(s, "heldout", ""): stream_seed(s, "heldout") for s in range(10)}
    seeds |= {(s, p, m): stream_seed(s, p, m) for s in range(10) for p in _PER_LOOP for m in ALL_METHODS}
    assert len(seeds) == 10 * (len(_PER_SEED) + 1 + len(_PER_LOOP) * len(ALL_METHODS))
    assert len(set(seeds.values())) == len(seeds)
    assert all(0 <= v < 2**63 for v in seeds.values())
    # 32-bit seeds (the environments' RandomState) of the loops are distinct too
    env = {stream_seed(s, "environment", m, bits=32) for s in range(10) for m in ALL_METHODS}
    assert len(env) == 10 * len(ALL_METHODS) and max(env) < 2**32


def test_a_stream_depends_on_its_seed_purpose_and_method_only():
    assert stream_seed(3, "learner", "active") == stream_seed(3, "learner", "active")
    assert stream_seed(3, "learner", "active") != stream_seed(4, "learner", "active")
    assert stream_seed(3, "d0") != stream_seed(3, "heldout")  # the old 100 + seed and 999 + offset collided
    with pytest.raises(ValueError, match="purpose must be one of"):
        stream_seed(3, "D0")
    with pytest.raises(ValueError, match="seed must be an int >= 0"):
        stream_seed(-1, "d0")


def _tiny(out, **kw) -> CuriosityConfig:
    base = dict(out=str(out), d0_size=8, iterations=3, test_size=4, curve_every=1, budgets=(3,), bootstrap_resamples=10,
                kappa=3, n_candidates=10, updates_per_push=1, batch_size=2, consolidate_epochs=2,
                consolidate_min_pushes=1, offline_max_epochs=2, checkpoint_every=2, workers=1, progress=False,
                scenario="distractor")
    return CuriosityConfig(**{**base, **kw})


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """Seed 3 alone with two methods, and seed 3 second of three seeds with those methods among others, reordered."""
    root = tmp_path_factory.mktemp("seeds")
    alone = _tiny(root / "alone", seeds=1, seed_offset=3, methods=("active", "random"))
    inside = _tiny(root / "inside", seeds=3, seed_offset=2, methods=("random_regions", "random", "active"))
    return (alone, run_curiosity_experiment(alone)), (inside, run_curiosity_experiment(inside))


def test_seed_3_alone_gives_what_seed_3_gives_inside_a_bigger_run(two_runs):
    (alone, table_a), (inside, table_b) = two_runs
    a, b = alone.out, inside.out
    d0a, d0b = load_dataset(f"{a}/seed_3/d0"), load_dataset(f"{b}/seed_3/d0")
    for key in d0a.keys(True, True):
        assert torch.equal(d0a[key], d0b[key]), key
    ma, mb = load_checkpoint(f"{a}/seed_3/offline.pt").state_dict(), load_checkpoint(f"{b}/seed_3/offline.pt").state_dict()
    assert ma.keys() == mb.keys() and all(torch.equal(ma[k], mb[k]) for k in ma)
    for method in ("active", "random"):  # each loop, whatever methods and seeds run beside it
        ra, rb = load_loop_result(a, method, 3), load_loop_result(b, method, 3)
        assert ra["history"] == rb["history"]
        for key in ra["pushes"].keys(True, True):
            assert torch.equal(ra["pushes"][key], rb["pushes"][key]), (method, key)
        assert torch.equal(ra["curve"]["heldout_sse"], rb["curve"]["heldout_sse"])
        for region, state in ra["learner"]["models"].items():
            assert all(torch.equal(v, rb["learner"]["models"][region][k]) for k, v in state.items())
    def row(table: dict) -> dict:  # Table 1's row of seed 3, less the seconds its consolidation took
        r = next(r for r in table["per_seed"] if r["seed"] == 3)
        for m in ("active", "random"):
            del r[m]["before_consolidation"]["consolidation_seconds"]
        return {k: r[k] for k in ("offline", "active", "random")}

    assert row(table_a) == row(table_b)


def test_the_seeds_of_a_run_have_their_own_data_and_models(two_runs):
    _, (inside, _) = two_runs
    d0s = [load_dataset(f"{inside.out}/seed_{s}/d0")["action"] for s in inside.seed_list]
    assert not torch.equal(d0s[0], d0s[1]) and not torch.equal(d0s[1], d0s[2])
    weights = [load_checkpoint(f"{inside.out}/seed_{s}/offline.pt").state_dict()["lstm.weight_ih"]
               for s in inside.seed_list]
    assert not torch.equal(weights[0], weights[1])


def test_a_run_folder_of_the_old_format_is_refused_with_how_to_re_run(tmp_path):
    stored = CuriosityConfig(out=str(tmp_path)).stored()
    (tmp_path / "config.json").write_text(json.dumps({"format": RUN_FORMAT, "format_version": 1,
                                                      "curio_version": curio.__version__, "config": stored}))
    with pytest.raises(ValueError, match=r"format_version 1 \(its random streams were seeded by list positions.*re-run"):
        load_config(tmp_path)
    with pytest.raises(ValueError, match="format_version 1"):
        run_curiosity_experiment(CuriosityConfig(**{**stored, "out": str(tmp_path)}), resume=True)


def test_each_loop_and_offline_training_of_a_run_is_its_own_metrics_stream(two_runs):
    _, (inside, _) = two_runs
    out = Path(inside.out)
    for seed in inside.seed_list:
        offline = out / "metrics" / f"offline_seed{seed}" / "scalars"
        assert (offline / "train_avg_sse.csv").read_text().startswith("1,")  # epoch 1 first
        for method in inside.methods:
            regions = out / f"seed_{seed}" / method / "metrics" / f"{method}_seed{seed}" / "scalars" / "regions.csv"
            assert [line.split(",")[0] for line in regions.read_text().splitlines()] == ["0", "1", "2", "3"]
