"""Replaying a finished loop's pushes (curio.experiments._replay): which pushes, or when."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from curio.experiments import CuriosityConfig, load_loop_result, replay_loop, replay_pushes, run_curiosity_experiment

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("replay") / "run"
    cfg = CuriosityConfig(out=str(out), scenario="distractor", seeds=2, d0_size=8, test_size=12, iterations=6,
                          offline_max_epochs=2, workers=1, kappa=3, n_candidates=20, updates_per_push=2, batch_size=2,
                          consolidate_epochs=0, curve_every=3, budgets=(3, 6), bootstrap_resamples=100, checkpoint_every=3,
                          methods=("active", "random_regions"), progress=False)
    run_curiosity_experiment(cfg)
    return out


def test_a_replay_is_deterministic_and_its_order_matters(run):
    a = replay_loop(run, "active", 0)
    assert (a["method"], a["seed"], a["order"]) == ("active", 0, "recorded")
    assert len(a["heldout_sse"]) == 12 and all(math.isfinite(e) and e > 0 for e in a["heldout_sse"])
    assert replay_loop(run, "active", 0)["heldout_sse"] == a["heldout_sse"]  # bit for bit
    assert a["loop_heldout_sse"] == load_loop_result(run, "active", 0)["curve"]["heldout_sse"][-1].tolist()
    assert a["n_regions"] >= 1
    shuffled = replay_loop(run, "active", 0, order="shuffled")
    assert shuffled["heldout_sse"] != a["heldout_sse"]  # the same pushes in another order train other models
    with pytest.raises(ValueError, match="order must be one of"):
        replay_loop(run, "active", 0, order="reversed")
    with pytest.raises(ValueError, match="method must be one of the run's methods"):
        replay_loop(run, "riac", 0)
    with pytest.raises(ValueError, match="seed must be one of the run's seeds"):
        replay_loop(run, "active", 5)


def test_replay_pushes_pairs_the_replays_by_seed(run):
    res = replay_pushes(run, workers=1, resamples=100, progress=False)
    assert res["methods"] == ["active", "random_regions"] and res["orders"] == ["recorded", "shuffled"]
    assert len(res["rows"]) == 8 and res["seeds"] == [0, 1] and res["scenario"] == "distractor"
    one = next(r for r in res["rows"] if (r["method"], r["seed"], r["order"]) == ("random_regions", 1, "shuffled"))
    direct = replay_loop(run, "random_regions", 1, order="shuffled")["heldout_sse"]
    assert one["heldout_all"] == pytest.approx(sum(direct) / len(direct))  # the same replay, on the pool
    means = res["means"]["all"]
    assert set(means) == {"active/recorded", "active/shuffled", "random_regions/recorded", "random_regions/shuffled",
                          "active/loop", "random_regions/loop"}
    c = res["comparisons"]["all"]
    assert set(c) == {"active: recorded replay vs the loop", "active: recorded vs shuffled",
                      "random_regions: recorded replay vs the loop", "random_regions: recorded vs shuffled",
                      "recorded: active vs random_regions", "shuffled: active vs random_regions"}
    cover = res["coverage"]["learnable"]["active/shuffled"]
    assert set(cover) == {"leaves", "region_pushes", "region_prior", "lineage_pushes"} and cover["leaves"] >= 1
    assert cover["lineage_pushes"] >= cover["region_pushes"] >= 0
    p = c["shuffled: active vs random_regions"]
    assert p["n"] == 2 and p["reference_mean"] == pytest.approx(means["active/shuffled"])
    with pytest.raises(ValueError, match="methods must be some of the run's methods"):
        replay_pushes(run, methods=["error_max"], progress=False)
    with pytest.raises(ValueError, match="orders must be a non-empty subset"):
        replay_pushes(run, orders=("backwards",), progress=False)


@pytest.mark.slow  # the script end to end; the library calls it makes are tested above in the default suite
def test_the_replay_script_writes_its_json_and_csv(run, tmp_path):
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "replay_pushes.py"), "--run", str(run), "--orders", "shuffled",
                           "--workers", "1", "--resamples", "50", "--no-progress"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads((run / "replay.json").read_text())
    assert res["orders"] == ["shuffled"] and "shuffled: active vs random_regions" in proc.stdout
    with (run / "replay.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 and {r["order"] for r in rows} == {"shuffled"}
    assert float(rows[0]["heldout_all"]) == pytest.approx(res["rows"][0]["heldout_all"])
    # Every sector's pushes are every push, in the same order: set beside the replays above, no difference at all.
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "replay_pushes.py"), "--run", str(run), "--orders", "shuffled",
                           "--sectors", "learnable", "unlearnable", "trivial", "--workers", "1", "--resamples", "50",
                           "--no-progress"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    again = json.loads((run / "replay_learnable_unlearnable_trivial.json").read_text())
    label = "active, shuffled: all pushes vs only learnable+unlearnable+trivial"
    p = again["against_all_pushes"]["all"][label]
    assert p["mean_difference"] == 0 and p["ratio"] == 1 and p["n"] == 2 and label in proc.stdout
    # One model at another learning rate: a file of its own, set beside the same replays of every push.
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "replay_pushes.py"), "--run", str(run), "--orders", "shuffled",
                           "--learner", "random", "--lr", "0.005", "--workers", "1", "--resamples", "50", "--no-progress"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    one = json.loads((run / "replay_random_lr0.005.json").read_text())
    assert (one["learner"], one["lr"], one["kappa"]) == ("random", 0.005, None) and "one model, lr 0.005" in proc.stdout
    assert {r["n_regions"] for r in one["rows"]} == {1}
    assert "active, shuffled: all pushes vs learner random, lr 0.005" in one["against_all_pushes"]["all"]
    bad = subprocess.run([sys.executable, str(REPO / "scripts" / "replay_pushes.py"), "--run", str(run), "--learner", "tree"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "--learner must be one of ['random_regions', 'random']" in bad.stderr
    bad = subprocess.run([sys.executable, str(REPO / "scripts" / "replay_pushes.py"), "--run", str(tmp_path / "none")],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "replay_pushes.py: error: --run: the run folder" in bad.stderr
    assert "does not exist" in bad.stderr and "Traceback" not in bad.stderr
    (tmp_path / "empty").mkdir()
    bad = subprocess.run([sys.executable, str(REPO / "scripts" / "replay_pushes.py"), "--run", str(tmp_path / "empty")],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "replay_pushes.py: error: --run: " in bad.stderr and "holds no curiosity run" in bad.stderr


def test_a_sector_selection_without_pushes_is_refused(run, tmp_path):
    from curio.envs import Scenario
    from curio.experiments import push_positions
    from curio.experiments._replay import _check_scenario_sectors

    with pytest.raises(ValueError, match="sectors: the run's 'paper' scenario has no 'trivial' sector"):
        _check_scenario_sectors(("trivial",), Scenario.paper())
    _check_scenario_sectors(("learnable",), Scenario.paper())
    _check_scenario_sectors(("trivial", "unlearnable"), Scenario.distractor())
    sector = Scenario.distractor().sector
    for seed in (0, 1):
        for method in ("active", "random_regions"):
            held = {sector(p) for p in push_positions(load_loop_result(run, method, seed)["pushes"])}
            for s in ("learnable", "unlearnable", "trivial"):
                if s not in held:
                    with pytest.raises(ValueError, match=f"sectors \\['{s}'\\] hold none of the pushes"):
                        replay_loop(run, method, seed, sectors=(s,))
    before = sorted(p.name for p in run.iterdir())
    from curio.experiments import _replay

    class Paper:  # the run's config as a paper run: its scenario has only learnable pushes
        def __init__(self, cfg):
            self._cfg = cfg

        def __getattr__(self, name):
            return getattr(self._cfg, name)

        def scenario_spec(self):
            return Scenario.paper()

    real = _replay.load_config
    try:
        _replay.load_config = lambda out: Paper(real(out))
        with pytest.raises(ValueError, match="sectors: the run's 'paper' scenario has no 'trivial' sector"):
            replay_pushes(run, orders=("recorded",), sectors=("trivial",), workers=1, resamples=20, progress=False)
    finally:
        _replay.load_config = real
    assert sorted(p.name for p in run.iterdir()) == before  # nothing written


def test_a_replay_can_keep_only_some_sectors_pushes(run):
    from curio.envs import Scenario
    from curio.experiments import push_positions

    sector = Scenario.distractor().sector
    for seed in (0, 1):
        positions = push_positions(load_loop_result(run, "active", seed)["pushes"])
        kept = sum(sector(p) in ("learnable", "trivial") for p in positions)
        r = replay_loop(run, "active", seed, order="shuffled", sectors=("learnable", "trivial"))
        assert r["pushes"] == kept and r["sectors"] == ["learnable", "trivial"]
        assert replay_loop(run, "active", seed)["pushes"] == len(positions) == 6
    none = replay_loop(run, "active", 0, sectors=("unlearnable", "learnable", "trivial"))
    assert none["heldout_sse"] == replay_loop(run, "active", 0)["heldout_sse"]  # every sector: every push, same order
    res = replay_pushes(run, orders=("shuffled",), sectors=("learnable",), workers=1, resamples=50, progress=False)
    assert res["sectors"] == ["learnable"] and len(res["rows"]) == 4
    for row in res["rows"]:
        positions = push_positions(load_loop_result(run, row["method"], row["seed"])["pushes"])
        assert row["pushes"] == sum(sector(p) == "learnable" for p in positions)
    for bad in ("learnable", (), ("easy",)):
        with pytest.raises(ValueError, match="sectors must be None"):
            replay_loop(run, "active", 0, sectors=bad)


def test_a_replay_can_use_another_split_threshold(run):
    big = replay_loop(run, "random_regions", 1, kappa=100)
    assert big["kappa"] == 100 and big["n_regions"] == 1  # 6 pushes never fill a region of 100
    small = replay_loop(run, "random_regions", 1, kappa=2)
    assert small["kappa"] == 2 and small["n_regions"] >= replay_loop(run, "random_regions", 1)["n_regions"] > 1
    assert replay_loop(run, "random_regions", 1, kappa=3)["heldout_sse"] == replay_loop(run, "random_regions", 1)["heldout_sse"]
    for bad in (1, 2.5, True):
        with pytest.raises(ValueError, match="kappa must be None"):
            replay_loop(run, "active", 0, kappa=bad)
    with pytest.raises(ValueError, match="kappa must be None"):
        replay_pushes(run, kappa=0, progress=False)


def test_a_replay_can_use_one_model_or_another_learning_rate(run):
    regions = replay_loop(run, "active", 0, order="shuffled")
    one = replay_loop(run, "active", 0, order="shuffled", learner="random")
    assert one["learner"] == "random" and one["kappa"] is None and one["n_regions"] == 1 < regions["n_regions"]  # 6 pushes split kappa-3 regions
    assert one["pushes"] == regions["pushes"] == 6 and one["heldout_sse"] != regions["heldout_sse"]
    # What each held-out push's model learned from: one model holds every push and all of D_0.
    from curio.envs import load_dataset

    d0 = int(load_dataset(run / "seed_0" / "d0").batch_size[0])
    assert one["heldout_region"] == [0] * 12 and one["heldout_region_pushes"] == [6] * 12
    assert one["heldout_region_prior"] == [d0] * 12 and one["heldout_lineage_pushes"] == [6] * 12
    leaves = dict(zip(regions["heldout_region"], zip(regions["heldout_region_pushes"], regions["heldout_region_prior"],
                                                     regions["heldout_lineage_pushes"])))
    assert sum(own for own, _, _ in leaves.values()) <= 6 and sum(prior for _, prior, _ in leaves.values()) <= d0
    assert all(own <= lineage <= 6 for own, _, lineage in leaves.values())
    assert any(own < lineage for own, _, lineage in leaves.values())  # a split leaf's model was trained before it
    assert replay_loop(run, "active", 0, order="shuffled", learner="random")["heldout_sse"] == one["heldout_sse"]
    assert regions["lr"] == 1e-2 and replay_loop(run, "active", 0, order="shuffled", lr=1e-2)["heldout_sse"] == regions["heldout_sse"]
    slow = replay_loop(run, "active", 0, order="shuffled", lr=1e-4)
    assert slow["lr"] == 1e-4 and slow["heldout_sse"] != regions["heldout_sse"]
    with pytest.raises(ValueError, match="learner must be one of"):
        replay_loop(run, "active", 0, learner="active")
    with pytest.raises(ValueError, match="the 'random' learner \\(one model\\) has none"):
        replay_loop(run, "active", 0, learner="random", kappa=5)
    for bad in (0, -1e-3, 2.0, float("nan"), True, "0.01"):
        with pytest.raises(ValueError, match="lr must be None"):
            replay_loop(run, "active", 0, lr=bad)
    with pytest.raises(ValueError, match="learner must be one of"):
        replay_pushes(run, learner="one", progress=False)


def test_a_restored_learner_replays_the_prior_it_is_given_and_only_that(run):
    """restore_learner(prior=D_0) gives the loop's learner with D_0 among each region's pushes, as in the loop."""
    from curio.envs import load_dataset
    from curio.experiments import load_config, restore_learner
    from curio.world_models import load_checkpoint

    cfg, d0 = load_config(run), load_dataset(run / "seed_0" / "d0")
    state = load_loop_result(run, "active", 0)["learner"]
    bare = restore_learner(load_checkpoint(run / "seed_0" / "offline.pt"), cfg, "active", state)
    replaying = restore_learner(load_checkpoint(run / "seed_0" / "offline.pt"), cfg, "active", state, prior=d0)
    assert bare.prior is None and replaying.prior is d0
    assert bare.history == replaying.history and sorted(bare.models) == sorted(replaying.models)
    d0_regions = replaying.iac.regions_of(replaying.space.from_recorded(d0.get(replaying.command_key)[:, 0]))
    total = 0
    for region in replaying.models:
        own = bare.region_pushes(region)
        n_own = 0 if own is None else own.batch_size[0]
        both = replaying.region_pushes(region)
        n_d0 = int((d0_regions == region).sum())
        assert (0 if both is None else both.batch_size[0]) == n_own + n_d0
        total += n_d0
    assert total == d0.batch_size[0] == 8  # every D_0 push lies in one region
