"""The experiment's scenarios, methods, learning curves and paired statistics."""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import math

import pytest
import torch

from curio.envs import PushCommandSpace, Scenario, collect_dataset, collect_pushes
from curio.experiments import ALL_METHODS, CuriosityConfig, interest_factory, run_loop
from curio.experiments._curves import band, learning_curves, write_curves
from curio.experiments._stats import (
    format_statistics,
    geometric_ratio,
    paired,
    paired_statistics,
    ratio_interval,
    write_statistics,
)
from curio.intrinsic import IAC, RIAC, ErrorMaxInterest, RegionLearner, UniformInterest
from curio.world_models import LSTMWorldModel, make_train_config


@pytest.fixture(scope="module")
def model():
    pushes = collect_pushes([2, 17, 1], [90.0, 70.0, 80.0], num_workers=1, progress=False)
    m = LSTMWorldModel(generator=torch.Generator().manual_seed(0))
    m.fit_normalization(pushes)
    return m


def _cfg(tmp_path, **kw) -> CuriosityConfig:
    base = dict(out=str(tmp_path), iterations=5, checkpoint_every=1, kappa=3, updates_per_push=1, batch_size=2,
                n_candidates=20, consolidate_epochs=0, progress=False, curve_every=2, bootstrap_resamples=200)
    return CuriosityConfig(**{**base, **kw})


def test_the_new_settings_and_their_defaults(tmp_path):
    cfg = CuriosityConfig(out=str(tmp_path))
    assert (cfg.scenario, cfg.methods, cfg.seed_offset) == ("paper", ("active", "random", "random_regions"), 0)
    assert cfg.seed_list == [0, 1, 2] and cfg.curve_points() == list(range(0, 301, 25))
    # on, with the minimum region size that made it help on held-out pushes of the tuning seeds
    assert (cfg.consolidate_epochs, cfg.consolidate_lr, cfg.consolidate_lr_decay, cfg.consolidate_min_pushes) == (150, 0.03, 0.99, 32)
    assert cfg.stat_budgets() == [100, 200, 300]
    tuned = _cfg(tmp_path, seeds=2, seed_offset=100, budgets=(4, 3, 1), scenario="distractor", methods=list(ALL_METHODS))
    assert tuned.seed_list == [100, 101] and tuned.curve_points() == [0, 2, 4, 5]
    assert tuned.stat_budgets() == [4, 5] and tuned.budgets == (1, 3, 4)  # 1 and 3 are no curve points
    assert interest_factory("active") is IAC and interest_factory("riac") is RIAC
    assert interest_factory("error_max") is ErrorMaxInterest
    for method, partition in (("random_regions", True), ("random", False)):
        f = interest_factory(method)
        assert f.func is UniformInterest and f.keywords == {"partition": partition}
    assert issubclass(RIAC, IAC)
    own = interest_factory("active_own")
    assert own.func is IAC and own.keywords == {"histories": "own"}
    spread = interest_factory("active_spread")
    assert spread.func is IAC and spread.keywords == {"pick": "spread"}
    both = interest_factory("active_own_spread")
    assert both.func is IAC and both.keywords == {"histories": "own", "pick": "spread"}
    young = interest_factory("active_own_spread_young")
    assert young.func is IAC and young.keywords == {"histories": "own", "pick": "spread", "young": "halved"}
    assert interest_factory("active_esplit").keywords == {"split": "errors"}
    esplit = interest_factory("active_own_spread_esplit")
    assert esplit.func is IAC and esplit.keywords == {"histories": "own", "pick": "spread", "split": "errors"}
    assert interest_factory("active_own_spread_floor").keywords == {"histories": "own", "pick": "spread", "floor": 0.01}
    assert interest_factory("active_own_spread_esplit_floor").keywords == {"histories": "own", "pick": "spread",
                                                                         "split": "errors", "floor": 0.01}
    assert interest_factory("active_own_spread_esplit_floor_rel").keywords == {
        "histories": "own", "pick": "spread", "split": "errors", "floor": 0.01, "progress": "relative"}
    assert interest_factory("active_own_spread_esplit_floor_std").keywords == {
        "histories": "own", "pick": "spread", "split": "errors", "floor": 0.01, "progress": "standardized"}
    assert interest_factory("active_esplit_floor").keywords == {"split": "errors", "floor": 0.01}
    assert interest_factory("active_spread_esplit_floor").keywords == {"pick": "spread", "split": "errors", "floor": 0.01}
    rre = interest_factory("random_regions_esplit")
    assert rre.func is UniformInterest and rre.keywords == {"partition": True, "split": "errors"}
    assert not tuned.learner_options("random_regions_esplit").epsilon < 1.0  # uniform: every choice random
    from curio.experiments import IAC_FAMILY

    assert set(IAC_FAMILY) <= set(ALL_METHODS) and IAC_FAMILY[0] == "active"
    # the family (named active...) is every method whose interest model is IAC itself; the oracle, an
    # OracleInterest, needs a scenario to be built
    factories = {m: interest_factory(m) for m in ALL_METHODS if m != "oracle"}
    iac = [m for m, f in factories.items() if f is IAC or getattr(f, "func", None) is IAC]
    assert IAC_FAMILY == tuple(iac)
    for m in IAC_FAMILY:  # greedy, as IAC; each IAC itself or a partial of it
        assert tuned.learner_options(m).epsilon == tuned.epsilon
        assert interest_factory(m) is IAC or interest_factory(m).func is IAC
    assert ALL_METHODS[:5] == ("active", "random", "random_regions", "riac", "error_max")  # the seeds they had
    assert ALL_METHODS.index("oracle") == 8 and ALL_METHODS.index("active_own_spread_esplit") == 11
    assert ALL_METHODS[12:] == ("active_own_spread_floor", "active_own_spread_esplit_floor", "random_regions_esplit",
                                "active_own_spread_esplit_floor_rel", "active_own_spread_esplit_floor_std",
                                "active_esplit_floor", "active_spread_esplit_floor")


def test_observation_noise_overrides_the_scenarios_and_keeps_old_digests(tmp_path):
    from curio.envs import Scenario

    default = _cfg(tmp_path, scenario="distractor")
    assert default.scenario_spec() == Scenario.distractor()
    assert "observation_noise" not in default.stored()  # runs from before the setting keep their digest
    quiet = _cfg(tmp_path, scenario="distractor", observation_noise=[0.0, 0.0])
    assert quiet.observation_noise == (0.0, 0.0) and quiet.scenario_spec().observation_noise == (0.0, 0.0)
    assert quiet.scenario_spec().friction_range == Scenario.distractor().friction_range
    assert quiet.stored()["observation_noise"] == (0.0, 0.0) and quiet.digest() != default.digest()
    with pytest.raises(ValueError, match="observation_noise.*paper"):
        _cfg(tmp_path, scenario="paper", observation_noise=(0.001, 0.01))
    # A run folder's config.json gives back the same settings, with and without the override.
    from curio.experiments import load_config
    from curio.experiments._curiosity import _start_run_folder

    for cfg, name in ((default, "a"), (quiet, "b")):
        cfg = dataclasses.replace(cfg, out=str(tmp_path / name))
        _start_run_folder(cfg, resume=False, overwrite=False)
        back = load_config(tmp_path / name)
        assert back.observation_noise == cfg.observation_noise and back.digest() == cfg.digest()


def test_consolidate_min_pushes_reaches_the_learner_and_keeps_old_digests(tmp_path):
    default = _cfg(tmp_path, consolidate_min_pushes=None)
    assert "consolidate_min_pushes" not in default.stored()  # runs from before the setting keep their digest
    assert default.learner_options("active").consolidate_min_pushes == 1
    assert _cfg(tmp_path).stored()["consolidate_min_pushes"] == 32
    set16 = _cfg(tmp_path, consolidate_min_pushes=16)
    assert set16.stored()["consolidate_min_pushes"] == 16 and set16.digest() != default.digest()
    assert all(set16.learner_options(m).consolidate_min_pushes == 16 for m in ("active", "random", "random_regions"))
    from curio.experiments import load_config
    from curio.experiments._curiosity import _start_run_folder

    cfg = dataclasses.replace(set16, out=str(tmp_path / "m"))
    _start_run_folder(cfg, resume=False, overwrite=False)
    assert load_config(tmp_path / "m").consolidate_min_pushes == 16


def test_hidden_size_shapes_the_offline_machine_and_keeps_old_digests(tmp_path):
    from curio.experiments._curiosity import _dataset, _offline_models

    assert "hidden_size" not in _cfg(tmp_path).stored()  # runs from before the setting keep their digest
    cfg = _cfg(tmp_path, hidden_size=3, offline_max_epochs=1, d0_size=4)
    assert cfg.stored()["hidden_size"] == 3 and cfg.digest() != _cfg(tmp_path).digest()
    d0 = _dataset(tmp_path / "seed_0" / "d0", 4, 0, [1, 2], False, 1)
    (model,) = _offline_models(cfg, [d0], tmp_path, seeds=[0])
    assert model.hidden_size == 3 and (tmp_path / "seed_0" / "offline.pt").is_file()
    # a region model starts as the offline machine's copy, so it has its size too
    learner = RegionLearner(model, PushCommandSpace(), cfg.learner_options("active"), make_train_config("default"))
    assert all(m.hidden_size == 3 for m in learner.models.values())
    with pytest.raises(ValueError, match="hidden_size.*offline"):
        _cfg(tmp_path, hidden_size=3, offline="some.pt")


def test_sector_positions_override_the_scenarios_and_keep_old_digests(model, tmp_path):
    from curio.experiments import load_config
    from curio.experiments._curiosity import _start_run_folder

    default = _cfg(tmp_path, scenario="distractor")
    assert "unlearnable_positions" not in default.stored() and "trivial_positions" not in default.stored()
    custom = _cfg(tmp_path, scenario="distractor", unlearnable_positions=[16, 1, 4, 7, 10, 13, 2, 5, 8])
    spec = custom.scenario_spec()
    assert custom.unlearnable_positions == (1, 2, 4, 5, 7, 8, 10, 13, 16)  # sorted, a tuple
    assert spec.name == "distractor-custom" and spec.positions("learnable") == (11, 14, 17)
    assert spec.positions("trivial") == Scenario.distractor().trivial_positions  # the other sector kept
    assert spec.observation_noise == Scenario.distractor().observation_noise
    assert custom.stored()["unlearnable_positions"] == custom.unlearnable_positions
    assert custom.digest() != default.digest()
    cfg = dataclasses.replace(custom, out=str(tmp_path / "c"))
    _start_run_folder(cfg, resume=False, overwrite=False)
    back = load_config(tmp_path / "c")
    assert back.unlearnable_positions == custom.unlearnable_positions and back.digest() == custom.digest()
    # The loop's environment has the custom sectors: every push but those from position 2 starts out of reach.
    test = collect_dataset(4, seed=5, num_workers=1, progress=False, scenario="distractor")
    trivial = _cfg(tmp_path, scenario="distractor", unlearnable_positions=[1], trivial_positions=list(range(3, 19)),
                   iterations=6, curve_every=6)
    res = run_loop(model, trivial, "random_regions", 0, tmp_path / "t", test=test)
    rest = collect_pushes([2], [90.0], num_workers=1, progress=False)["polyflap_pose"][0, 0]
    positions = [h["position"] for h in res["history"]]
    assert len(positions) == 6 and any(p >= 3 for p in positions)
    for p, pose in zip(positions, res["pushes"]["next", "polyflap_pose"][:, 0]):  # after the first step
        moved = float((pose[:2] - rest[:2]).norm())
        assert (moved > 0.3) if p >= 3 else (moved < 0.02), (p, moved)
    with pytest.raises(ValueError, match="unlearnable_positions.*paper"):
        _cfg(tmp_path, scenario="paper", unlearnable_positions=(1,))
    with pytest.raises(ValueError, match="disjoint"):
        _cfg(tmp_path, scenario="distractor", unlearnable_positions=(1, 2), trivial_positions=(2, 3))
    with pytest.raises(ValueError, match="at least one start position learnable"):
        _cfg(tmp_path, scenario="distractor", unlearnable_positions=tuple(range(1, 10)), trivial_positions=tuple(range(10, 19)))


def test_floor_reaches_the_floor_methods_learner_and_keeps_old_digests(model, tmp_path):
    from curio.experiments import FLOOR_METHODS, load_config
    from curio.experiments._curiosity import _start_run_folder

    assert FLOOR_METHODS == tuple(m for m in ALL_METHODS if m != "oracle"
                                  and getattr(interest_factory(m), "keywords", {}).get("floor") == 0.01)
    assert len(FLOOR_METHODS) == 6
    default = _cfg(tmp_path, methods=("active_own_spread_esplit_floor", "random_regions"))
    assert default.floor is None and "floor" not in default.stored()  # runs from before the setting keep their digest
    low = dataclasses.replace(default, floor=0.003)
    assert low.stored()["floor"] == 0.003 and low.digest() != default.digest()
    cfg = dataclasses.replace(low, out=str(tmp_path / "f"))
    _start_run_folder(cfg, resume=False, overwrite=False)
    assert load_config(tmp_path / "f").floor == 0.003
    esf = interest_factory("active_own_spread_esplit_floor", floor=0.003)
    assert esf.func is IAC and esf.keywords == {"histories": "own", "pick": "spread", "split": "errors", "floor": 0.003}
    assert interest_factory("riac", floor=0.003) is RIAC and interest_factory("active", floor=0.003) is IAC
    # The loop's learner has it (a state round trip of the finished loop's interest model).
    test = collect_dataset(4, seed=5, num_workers=1, progress=False)
    res = run_loop(model, dataclasses.replace(low, iterations=4, curve_every=4), "active_own_spread_esplit_floor", 0,
                   tmp_path / "loop", test=test)
    assert res["learner"]["iac"]["options"]["floor"] == 0.003 and res["learner"]["iac"]["options"]["split"] == "errors"
    for bad in (-0.1, 1.5, float("nan"), True, "0.01"):
        with pytest.raises(ValueError, match="floor must be None or a number in"):
            dataclasses.replace(default, floor=bad)
    with pytest.raises(ValueError, match="floor must be None when no method has a floor"):
        _cfg(tmp_path, floor=0.01)  # the default methods: active, random, random_regions


@pytest.mark.parametrize("field, value", [("scenario", "maze"), ("scenario", None), ("seed_offset", -1), ("seed_offset", 1.5),
                                          ("curve_every", 0), ("budgets", ()), ("budgets", (0,)), ("budgets", (5, 5)),
                                          ("budgets", "100"), ("methods", ("riac", "riac")), ("methods", ("iac(floor=2)",)),
                                          ("methods", ("active", "iac")), ("methods", ("greedy",)),
                                          ("bootstrap_resamples", 0), ("observation_noise", (0.003,)),
                                          ("observation_noise", (0.5, 0.0)), ("observation_noise", "0.003"),
                                          ("consolidate_min_pushes", 0), ("consolidate_min_pushes", 2.5),
                                          ("hidden_size", 0), ("hidden_size", 4.0), ("hidden_size", True),
                                          ("unlearnable_positions", (0,)), ("unlearnable_positions", ()),
                                          ("unlearnable_positions", "1 4"), ("trivial_positions", (3, 3)),
                                          ("trivial_positions", (19,)), ("trivial_positions", (2.5,))])
def test_bad_new_settings_are_refused_by_name(tmp_path, field, value):
    with pytest.raises(ValueError, match=field):
        _cfg(tmp_path, **{field: value})
    with pytest.raises(ValueError, match="no interest model is named .greedy.; the names are iac, riac, error_max, uniform, oracle"):
        interest_factory("greedy")


def test_curves_are_recorded_at_their_points_and_a_killed_distractor_loop_resumes_to_the_same_result(model, tmp_path,
                                                                                                    caplog):
    test = collect_dataset(6, seed=5, num_workers=1, progress=False, scenario="distractor")
    cfg = _cfg(tmp_path, scenario="distractor", iterations=5)
    for method in ("riac", "random_regions"):
        whole = run_loop(model, cfg, method, 0, tmp_path / f"{method}_whole", test=test)
        curve = whole["curve"]
        assert curve["pushes"].tolist() == [0, 2, 4, 5] and curve["heldout_sse"].shape == (4, 6)
        assert bool((curve["heldout_sse"] > 0).all()) and not torch.equal(curve["heldout_sse"][0], curve["heldout_sse"][-1])
        with pytest.raises(KeyboardInterrupt):
            run_loop(model, cfg, method, 0, tmp_path / f"{method}_killed", test=test, stop_after=3)
        with caplog.at_level(logging.INFO, logger="curio"):
            resumed = run_loop(model, cfg, method, 0, tmp_path / f"{method}_killed", test=test)
        ckpt = tmp_path / f"{method}_killed" / "checkpoint.pt"
        assert f"{method} seed 0 resumes from checkpoint {ckpt} at 3 of 5 pushes" in caplog.messages  # said so, once
        assert sum("resumes from checkpoint" in m for m in caplog.messages) == 1
        caplog.clear()
        assert torch.equal(resumed["pushes"]["next", "polyflap_pose"], whole["pushes"]["next", "polyflap_pose"])
        assert torch.equal(resumed["curve"]["heldout_sse"], curve["heldout_sse"])
        assert [h["position"] for h in resumed["history"]] == [h["position"] for h in whole["history"]]
        again = run_loop(model, cfg, method, 0, tmp_path / f"{method}_whole", test=test)  # read back from result.pt
        assert torch.equal(again["curve"]["heldout_sse"], curve["heldout_sse"])
    # The loop's environment is the scenario's: its unlearnable pushes are perturbed (start pose moved or turned).
    res = run_loop(model, dataclasses.replace(cfg, iterations=4, curve_every=4), "random_regions", 3, tmp_path / "x", test=test)
    first = res["pushes"]["next", "polyflap_pose"][:, 0]  # the pose after the first step, where the perturbation is
    sectors = [Scenario.distractor().sector(h["position"]) for h in res["history"]]
    assert len(sectors) == 4 and "unlearnable" in sectors  # (the trivial sector: the custom-sector test)
    rest = collect_pushes([2], [90.0], num_workers=1, progress=False)["polyflap_pose"][0, 0]
    for s, pose in zip(sectors, first):
        moved = float((pose[:2] - rest[:2]).norm())
        assert {"trivial": moved > 0.3, "unlearnable": 0 < moved < 0.03, "learnable": moved < 1e-6}[s], (s, moved)


def test_paired_statistics_on_a_known_input():
    p = paired([1.0, 2.0, 3.0, 4.0], [2.0, 3.0, 4.0, 5.5], resamples=2000)
    assert p["mean_difference"] == pytest.approx(1.125) and p["reference_wins"] == 4 and p["ties"] == 0
    assert 1.0 <= p["ci_low"] <= 1.125 <= p["ci_high"] <= 1.5 and p["ci_excludes_zero"]
    assert p["ratio"] == pytest.approx(2.5 / 3.625)
    q = paired([1.0, 3.0, 2.0], [2.0, 2.0, 2.0], resamples=2000)
    assert q["reference_wins"] == 1 and q["ties"] == 1 and not q["ci_excludes_zero"] and q["mean_difference"] == 0
    assert paired([1.0, 2.0], [1.5, 1.0], resamples=50) == paired([1.0, 2.0], [1.5, 1.0], resamples=50)  # seeded
    hi = paired([3.0, 4.0], [1.0, 2.0], lower_is_better=False, resamples=100)
    assert hi["mean_difference"] == 2.0 and hi["reference_wins"] == 2
    with pytest.raises(ValueError, match="equally long"):
        paired([1.0], [1.0, 2.0])
    with pytest.raises(ValueError, match="finite"):
        paired([math.nan], [1.0])
    b = band(torch.tensor([[1.0, 5.0], [1.0, 7.0], [1.0, 6.0]]), resamples=500)
    assert b["mean"] == [1.0, 6.0] and b["ci_low"][0] == b["ci_high"][0] == 1.0 and 5.0 <= b["ci_low"][1] < 6.0 < b["ci_high"][1] <= 7.0


def _fake_results(cfg, methods, seeds):
    """Loop results whose curves and positions are known: active beats random_regions by 0.1 on the learnable part."""
    points = cfg.curve_points()
    test_sectors = ["learnable", "unlearnable", "learnable", "trivial"]
    out = {}
    for m in methods:
        for s in seeds:
            base = torch.tensor([1.0, 5.0, 1.0, 0.0], dtype=torch.float64)
            sse = torch.stack([base * (1 - 0.1 * k) - (0.1 * s if m == "active" else 0.0) * (base == 1.0) for k in range(len(points))])
            positions = [2 if m == "active" else 1] * cfg.iterations  # active: learnable only; rival: unlearnable only
            out[(m, s)] = {"curve": {"pushes": torch.tensor(points), "heldout_sse": sse},
                           "history": [{"position": p} for p in positions], "heldout_final": sse[-1]}
    return out, test_sectors


def test_learning_curves_statistics_and_their_files(tmp_path):
    cfg = _cfg(tmp_path, scenario="distractor", methods=("active", "random_regions"), seeds=3, seed_offset=1,
               iterations=4, budgets=(2, 4))
    results, test_sectors = _fake_results(cfg, cfg.methods, cfg.seed_list)
    curves = learning_curves(cfg, results, test_sectors, Scenario.distractor())
    assert curves["points"] == [0, 2, 4] and curves["sectors"] == ["all", "learnable", "unlearnable", "trivial"]
    act = curves["heldout"]["active"]["learnable"]
    assert act["per_seed"][2] == pytest.approx([0.7, 0.6, 0.5])  # seed 3: 1 - 0.1 * k - 0.1 * 3 at point k
    assert curves["heldout"]["random_regions"]["unlearnable"]["mean"] == pytest.approx([5.0, 4.5, 4.0])
    assert curves["shares"]["active"]["learnable"]["cumulative"]["mean"][1:] == [1.0, 1.0]
    assert curves["shares"]["random_regions"]["unlearnable"]["window"]["mean"][1:] == [1.0, 1.0]
    stats = paired_statistics(curves, cfg)
    p = stats["heldout"]["4"]["learnable"]["random_regions"]
    assert p["mean_difference"] == pytest.approx(0.2) and p["reference_wins"] == 3 and p["ci_excludes_zero"]
    assert stats["heldout"]["2"]["trivial"]["random_regions"]["ties"] == 3
    assert stats["shares"]["2"]["unlearnable"]["random_regions"]["mean_difference"] == pytest.approx(1.0)
    assert stats["final"] == {}  # no consolidation pass: the last machines are the last curve point's
    consolidated = paired_statistics(curves, dataclasses.replace(cfg, consolidate_epochs=2))
    assert consolidated["final"]["learnable"]["random_regions"]["reference_wins"] == 3
    written = write_curves(curves, tmp_path) + write_statistics(stats, tmp_path)
    assert all(p.stat().st_size > 0 for p in written)
    rows = list(csv.DictReader((tmp_path / "curves.csv").open()))
    assert len(rows) == 2 * 4 * 3 and set(rows[0]) >= {"method", "sector", "pushes", "mean", "ci_low", "ci_high", "seed_1"}
    r = next(x for x in rows if x["method"] == "active" and x["sector"] == "learnable" and x["pushes"] == "0")
    assert float(r["seed_3"]) == pytest.approx(0.7) and float(r["mean"]) == pytest.approx(0.8)
    shares = list(csv.DictReader((tmp_path / "sector_shares.csv").open()))
    assert len(shares) == 2 * 3 * 2 * 2
    assert json.loads((tmp_path / "statistics.json").read_text())["heldout"]["4"]["learnable"]["random_regions"]["reference_wins"] == 3
    assert json.loads((tmp_path / "curves.json").read_text())["shares"]["active"]["learnable"]["cumulative"]["mean"][0] is None
    md = (tmp_path / "statistics.md").read_text()
    assert "| 4 | learnable | random_regions |" in md and "wins 3/3" in md and md == format_statistics(stats) + "\n"
    for fig in ("learning_curves.png", "sector_shares.png"):
        assert (tmp_path / fig).read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(ValueError, match="curve points"):
        learning_curves(dataclasses.replace(cfg, curve_every=1), results, test_sectors, Scenario.distractor())


def test_the_statistics_state_comparisons_and_judge_against_no_threshold(tmp_path):
    cfg = _cfg(tmp_path, scenario="distractor", methods=("active", "random_regions"), seeds=2, iterations=300,
               curve_every=100, budgets=(100, 300))
    results, test_sectors = _fake_results(cfg, cfg.methods, cfg.seed_list)
    stats = paired_statistics(learning_curves(cfg, results, test_sectors, Scenario.distractor()), cfg)
    assert "targets" not in stats and set(stats["shares"]) == {"100", "300"}
    # the share of the first 100 pushes in the unlearnable sector: active none, uniform choice all of them
    share = stats["shares"]["100"]["unlearnable"]["random_regions"]
    assert share["reference_mean"] == 0.0 and share["rival_mean"] == 1.0 and share["reference_wins"] == 2
    trivial = stats["shares"]["100"]["trivial"]["random_regions"]
    assert trivial["rival_mean"] == 0.0 and trivial["ratio"] is None  # no ratio of a mean of 0: undefined, not NaN
    md = format_statistics(stats)
    assert "ratio undefined" in md and "target" not in md.lower() and "met" not in md.lower().split()


def test_the_ratio_over_the_offline_machine_carries_an_interval_over_seeds():
    off = [0.004, 0.004, 0.004, 0.004]
    act = [0.0016, 0.0016, 0.0020, 0.0020]  # per seed 0.40, 0.40, 0.50, 0.50: the ratio of means is 0.45
    r = ratio_interval(act, off, resamples=2000)
    assert r["ratio"] == pytest.approx(0.45) and 0.40 <= r["ci_low"] < 0.45 < r["ci_high"] <= 0.50
    assert r["numerator_lower"] == 4 and ratio_interval(act, off, resamples=2000) == r  # seeded
    for bad, match in (((act, off[:3]), "equally long"), (([math.nan], [1.0]), "finite"), (([1.0], [0.0]), "> 0")):
        with pytest.raises(ValueError, match=match):
            ratio_interval(*bad)
    with pytest.raises(ValueError, match="resamples"):
        ratio_interval(act, off, resamples=0)


def test_the_geometric_ratio_weighs_every_seed_alike():
    # nine seeds where the reference is 10 % worse, one where the rival is 5x worse: by the ratio of means the
    # reference is 22 % lower, by the geometric mean of the per-seed ratios 7 %, by the median ratio 10 % higher
    ref, rival = [1.1] * 9 + [1.0], [1.0] * 9 + [5.0]
    p, g = paired(ref, rival, resamples=2000), geometric_ratio(ref, rival, resamples=2000)
    assert p["ratio"] == pytest.approx(10.9 / 14.0)
    assert g["geometric_mean_ratio"] == pytest.approx(math.exp((9 * math.log(1.1) + math.log(0.2)) / 10))
    assert 0.92 < g["geometric_mean_ratio"] < 0.93
    assert g["median_ratio"] == pytest.approx(1.1) and g["reference_lower"] == 1 and g["n"] == 10
    assert g["ci_low"] <= g["geometric_mean_ratio"] <= g["ci_high"]
    same = geometric_ratio([2.0, 3.0, 4.0], [4.0, 6.0, 8.0], resamples=500)  # every seed at 0.5: a point interval
    assert same["geometric_mean_ratio"] == pytest.approx(0.5) and same["ci_low"] == pytest.approx(0.5)
    assert same["ci_high"] == pytest.approx(0.5) and same["ci_excludes_one"] and same["median_ratio"] == 0.5
    assert geometric_ratio(ref, rival, resamples=300) == geometric_ratio(ref, rival, resamples=300)  # seeded
    for bad, match in (((ref, rival[:3]), "equally long"), (([math.nan], [1.0]), "finite"), (([1.0], [-1.0]), "> 0"),
                       (([0.0], [1.0]), "> 0")):
        with pytest.raises(ValueError, match=match):
            geometric_ratio(*bad)


def test_paired_statistics_give_the_ratio_over_offline_and_the_consolidation(tmp_path):
    cfg = _cfg(tmp_path, methods=("active", "random"), seeds=4, iterations=4, budgets=(2, 4), consolidate_epochs=2)
    results, test_sectors = _fake_results(cfg, cfg.methods, cfg.seed_list)
    curves = learning_curves(cfg, results, test_sectors, Scenario.paper())
    assert curves["sectors"] == ["all"]
    act = [0.0016, 0.0016, 0.0020, 0.0019]  # per seed 0.40, 0.40, 0.50, 0.475 of the offline machine's
    held, held_before = [0.0030, 0.0029, 0.0031, 0.0030], [0.0031, 0.0030, 0.0031, 0.0031]
    per_seed = [{"offline": {"avg_sse": 0.004, "heldout_avg_sse": 0.005},
                 "active": {"avg_sse": a, "heldout_avg_sse": h, "before_consolidation": {"avg_sse": 0.002, "heldout_avg_sse": hb}},
                 "random": {"avg_sse": 0.003, "heldout_avg_sse": 0.003}} for a, h, hb in zip(act, held, held_before)]
    table = {"offline": {"avg_sse": 0.004, "heldout_avg_sse": 0.005}, "per_seed": per_seed,
             "active": {"avg_sse": sum(act) / 4, "heldout_avg_sse": sum(held) / 4,
                        "before_consolidation": {"avg_sse": 0.002, "heldout_avg_sse": sum(held_before) / 4}},
             "random": {"avg_sse": 0.003, "heldout_avg_sse": 0.003}}
    stats = paired_statistics(curves, cfg, table)
    r = stats["over_offline"]
    assert r["method"] == "active" and r["ratio"] == pytest.approx(0.44375) and r["numerator_lower"] == 4
    assert r["ci_low"] < 0.44375 < r["ci_high"] and "targets" not in stats
    c = stats["consolidation"]["active"]
    assert c["mean_difference"] == pytest.approx(0.000075) and c["reference_wins"] == 3 and c["ties"] == 1
    assert "random" not in stats["consolidation"]
    assert f"active / offline, Avg SSE on D0 u D1: 0.444 [95% CI {r['ci_low']:.3f}, {r['ci_high']:.3f}]; " \
           "active lower on 4/4 seeds" in format_statistics(stats)


def test_uniform_loops_on_the_batch_path_equal_a_collector_driving_the_env(model, tmp_path):
    """The random baselines draw their commands ahead and simulate them at once (no Collector); the pushes, the
    errors and the learned models are those a Collector driving the TorchRL env with CuriosityPolicy gives."""
    from torchrl.collectors import Collector

    from curio.envs import EPISODE_STEPS, PushCommandSpace, make_push_env
    from curio.experiments._curiosity import _loop_env_seed
    from curio.experiments._seeds import stream_seed
    from curio.intrinsic import CuriosityPolicy, RegionLearner
    from curio.world_models import make_train_config

    cfg = _cfg(tmp_path, scenario="distractor", iterations=5, checkpoint_every=2, updates_per_push=2)
    method, seed = "random_regions", 0
    res = run_loop(model, cfg, method, seed, tmp_path / "batched")
    learner = RegionLearner(model, PushCommandSpace(), cfg.learner_options(method), make_train_config("default", lr=cfg.lr),
                            seed=stream_seed(seed, "learner", method), interest=interest_factory(method))
    env = make_push_env(scenario="distractor", seed=_loop_env_seed(cfg, method, seed))
    collector = Collector(env, CuriosityPolicy(learner), frames_per_batch=EPISODE_STEPS, total_frames=EPISODE_STEPS * 5)
    pushes = []
    for batch in collector:
        push = batch.reshape(-1).exclude("collector")
        learner.observe(push)
        pushes.append(push)
    collector.shutdown()
    pushes = torch.stack(pushes)
    assert set(res["pushes"].keys(True, True)) == set(pushes.keys(True, True))
    for key in pushes.keys(True, True):
        assert torch.equal(res["pushes"][key], pushes[key]), key
    assert [(h["position"], h["region"], h["error"]) for h in res["history"]] == [
        (h["position"], h["region"], h["error"]) for h in learner.history]
    for region, state in learner.state_dict()["models"].items():
        for name, value in state.items():
            assert torch.equal(res["learner"]["models"][region][name], value), (region, name)


def test_a_custom_sector_run_and_its_loops_read_back(tmp_path):
    import shutil

    from curio.experiments import load_loop_result, push_positions, run_curiosity_experiment

    out = tmp_path / "run"
    cfg = _cfg(out, scenario="distractor", unlearnable_positions=(1, 2, 4, 5, 7, 8, 10, 13, 16), seeds=1, d0_size=8,
               test_size=9, iterations=4, offline_max_epochs=2, workers=1, budgets=(2, 4), methods=("active", "random_regions"))
    run_curiosity_experiment(cfg)
    stats = json.loads((out / "statistics.json").read_text())
    assert stats["scenario"] == "distractor-custom"
    meta = json.loads((out / "heldout" / "metadata.json").read_text())
    assert meta["scenario"]["unlearnable_positions"] == [1, 2, 4, 5, 7, 8, 10, 13, 16]
    r = load_loop_result(out, "active", 0)
    assert len(r["history"]) == 4 and r["curve"]["pushes"].tolist() == [0, 2, 4]
    assert r["curve"]["heldout_sse"].shape == (3, 9) and bool((r["curve"]["heldout_sse"] > 0).all())
    assert [h["position"] for h in r["history"]] == push_positions(r["pushes"])  # the history is the pushes'
    with pytest.raises(ValueError, match="method must be one of the run's methods"):
        load_loop_result(out, "riac", 0)
    with pytest.raises(ValueError, match=r"seed must be one of the run's seeds \[0\]"):
        load_loop_result(out, "active", 1)
    shutil.copy(out / "seed_0" / "random_regions" / "result.pt", out / "seed_0" / "active" / "result.pt")
    with pytest.raises(ValueError, match="written by another run"):  # another loop's file is not read as this one's
        load_loop_result(out, "active", 0)
    (out / "seed_0" / "active" / "result.pt").unlink()
    with pytest.raises(FileNotFoundError, match="has not finished"):
        load_loop_result(out, "active", 0)


def test_the_oracle_sends_its_greedy_pushes_to_the_learnable_sector_and_needs_sectors(model, tmp_path):
    from curio.experiments import restore_learner
    from curio.intrinsic import OracleInterest

    space = PushCommandSpace()
    commands = torch.stack([space.encode(p, 75.0) for p in space.start_positions])
    for spec in (Scenario.distractor(),
                 CuriosityConfig(out=str(tmp_path), scenario="distractor",
                                 unlearnable_positions=(1, 4, 7, 10, 13, 16, 2, 5, 8)).scenario_spec()):
        f = interest_factory("oracle", spec)
        marked = f.keywords["worth"](commands)
        assert f.func is OracleInterest and marked.dtype == torch.bool
        assert [p for p, m in zip(space.start_positions, marked.tolist()) if m] == list(spec.positions("learnable"))
    with pytest.raises(ValueError, match="method 'oracle' needs a scenario with sectors .*got 'paper'"):
        interest_factory("oracle")
    with pytest.raises(ValueError, match="CuriosityConfig.methods may hold 'oracle' only in a scenario with sectors"):
        _cfg(tmp_path, methods=("active", "oracle"))
    cfg = _cfg(tmp_path, scenario="distractor", iterations=12, methods=("oracle",))
    res = run_loop(model, cfg, "oracle", 0, tmp_path / "oracle")
    greedy = [h for h in res["history"] if not h["random"]]
    assert 3 <= len(greedy) < 12  # epsilon 0.3 of 12
    assert all(Scenario.distractor().sector(h["position"]) == "learnable" for h in greedy)
    assert res["history"][-1]["n_regions"] > 1  # it grows IAC's partition
    restored = restore_learner(model, cfg, "oracle", res["learner"])
    assert isinstance(restored.iac, OracleInterest) and restored.history == res["history"]
    for _ in range(20):  # the restored oracle keeps its knowledge (not saved in the state)
        c = restored.iac.sample()
        assert restored.iac.last_sample_random or Scenario.distractor().sector(space.decode(c)[0]) == "learnable"
