"""The active loop: region learner, collector policy, ensemble, checkpoints and resume."""

from __future__ import annotations

import copy
import dataclasses

import pytest
import torch
from torchrl.collectors import Collector

from _compare import assert_load_refused, same_state

from curio.envs import EPISODE_STEPS, PushCommandSpace, collect_pushes, make_push_env
from curio.experiments import CuriosityConfig, run_loop
from curio.intrinsic import (
    BoxCommandSpace,
    CuriosityPolicy,
    LearnerOptions,
    RegionEnsemble,
    RegionLearner,
)
from curio.world_models import LSTMWorldModel, sequence_errors


@pytest.fixture(scope="module")
def model():
    pushes = collect_pushes([2, 17, 11, 5], [90.0, 90.0, 70.0, 100.0], num_workers=1, progress=False)
    m = LSTMWorldModel(generator=torch.Generator().manual_seed(0))
    m.fit_normalization(pushes)
    return m


def _run(learner: RegionLearner, n: int) -> list:
    env = make_push_env()
    collector = Collector(env, CuriosityPolicy(learner), frames_per_batch=EPISODE_STEPS, total_frames=EPISODE_STEPS * n)
    pushes = []
    try:
        for batch in collector:
            push = batch.reshape(-1).exclude("collector")
            learner.observe(push)
            pushes.append(push)
    finally:
        collector.shutdown()
    return pushes


def test_command_space_round_trip_and_sampler():
    space = PushCommandSpace()
    for position in (1, 9, 10, 18):
        assert space.decode(space.encode(position, 73.0)) == (position, 73.0)
    cands = space.sampler(500, torch.Generator().manual_seed(0))
    assert ((cands >= space.low) & (cands <= space.high)).all()
    assert {space.decode(c)[0] for c in cands} == set(range(1, 19))
    with pytest.raises(ValueError, match="position"):
        space.encode(19, 90.0)
    with pytest.raises(ValueError, match="motor_command"):
        space.from_motor_command(torch.zeros(3))


def test_pushes_reach_their_regions_buffer_and_splits_divide_it(model):
    learner = RegionLearner(model, PushCommandSpace(), LearnerOptions(kappa=3, updates_per_push=1, batch_size=2), seed=0)
    pushes = _run(learner, 10)
    assert len(learner.iac.events) >= 2
    assert sorted(learner.models) == sorted(r.id for r in learner.iac.regions)
    total = 0
    for region in learner.iac.regions:
        buffer = learner.buffers[region.id]
        assert len(buffer) == region.n_samples
        total += len(buffer)
        if len(buffer):
            stored = buffer.storage[torch.arange(len(buffer))]
            commands = learner.space.from_motor_command(stored["next", "motor_command"][:, 0])
            assert learner.iac.regions_of(commands).tolist() == [region.id] * len(buffer)
    assert total == len(pushes) == 10
    # Each push was made with a command the learner drew: theta in whole degrees, as its sampler draws.
    assert all(abs(h["theta_deg"] - round(h["theta_deg"])) < 1e-3 for h in learner.history)


def test_children_inherit_weights_optimiser_and_histories(model):
    learner = RegionLearner(model, PushCommandSpace(), LearnerOptions(kappa=3, updates_per_push=1, batch_size=2), seed=1)
    env = make_push_env()
    policy = CuriosityPolicy(learner)
    for _ in range(12):
        parent = {k: {n: v.clone() for n, v in m.state_dict().items()} for k, m in learner.models.items()}
        parent_opt = {k: copy.deepcopy(o.state_dict()["state"]) for k, o in learner.optimizers.items()}
        errors = {r.id: list(r.errors) for r in learner.iac.regions}
        n_events = len(learner.iac.events)
        push = env.rollout(EPISODE_STEPS, policy)
        result = learner.observe(push)
        if len(learner.iac.events) > n_events:
            event = learner.iac.events[-1]
            other = event.right if result["region"] == event.left else event.left
            for name, value in learner.models[other].state_dict().items():
                assert torch.equal(value, parent[event.parent][name]), name
            assert list(learner.iac.node(other).errors) == errors[event.parent]
            assert list(learner.iac.node(result["region"]).errors) == errors[event.parent] + [pytest.approx(result["error"])]
            assert event.parent not in learner.models
            other_state = learner.optimizers[other].state_dict()["state"]
            assert other_state.keys() == parent_opt[event.parent].keys()
            for i, st in other_state.items():
                for name, value in st.items():
                    assert torch.equal(torch.as_tensor(value), torch.as_tensor(parent_opt[event.parent][i][name]))
            break
    else:
        pytest.fail("no split in 12 pushes with kappa=3")


def test_error_is_recorded_before_or_after_the_update(model):
    push = collect_pushes([17], [90.0], num_workers=1, progress=False)[0]
    errors = {}
    for timing in ("before", "after"):
        learner = RegionLearner(model, PushCommandSpace(), LearnerOptions(updates_per_push=20, batch_size=1, error_timing=timing), seed=0)
        learner.next_command()
        learner.pending = learner.space.from_motor_command(push["next", "motor_command"][0])
        errors[timing] = learner.observe(push)["error"]
    untrained = float(sequence_errors(model, push.unsqueeze(0))[0])
    assert errors["before"] == pytest.approx(untrained, rel=1e-5)
    assert errors["after"] < 0.5 * errors["before"]


def test_a_pushed_command_that_is_not_the_pending_one_is_refused(model):
    learner = RegionLearner(model, PushCommandSpace(), seed=0)
    learner.next_command()
    learner.pending = learner.space.encode(1, 60.0)
    push = collect_pushes([18], [119.0], num_workers=1, progress=False)[0]
    with pytest.raises(ValueError, match="pending command"):
        learner.observe(push)


def test_ensemble_routes_each_sequence_to_its_region_model(model):
    learner = RegionLearner(model, PushCommandSpace(), LearnerOptions(kappa=3, updates_per_push=2, batch_size=2), seed=2)
    pushes = torch.stack(_run(learner, 8))
    ensemble = learner.ensemble()
    assert isinstance(ensemble, RegionEnsemble) and len(ensemble.members) == len(learner.models)
    # Each push's region, found by the interest model itself (not by the ensemble's routing under test).
    regions = learner.iac.regions_of(learner.space.from_motor_command(pushes["next", "motor_command"][:, 0]))
    assert len(regions.unique()) >= 2  # the routing has more than one model to choose from
    assert torch.equal(ensemble.regions_of(pushes), regions)
    expected = torch.stack([sequence_errors(learner.models[int(r)], pushes[i : i + 1])[0] for i, r in enumerate(regions)])
    assert torch.allclose(ensemble.sequence_errors(pushes), expected, rtol=1e-5, atol=1e-7)
    forecast = ensemble.open_loop_forecast(pushes)
    assert forecast.shape == (8, EPISODE_STEPS, 6)
    out = ensemble(pushes.clone())
    assert out["next", "polyflap_pose_pred"].shape == (8, EPISODE_STEPS, 6)
    stats = ensemble.evaluate(pushes)
    assert stats["avg_sse"] == pytest.approx(float(expected.mean()), rel=1e-5)


def test_learner_state_dict_round_trip_continues_identically(model):
    a = RegionLearner(model, PushCommandSpace(), LearnerOptions(kappa=3, updates_per_push=1, batch_size=2), seed=3)
    _run(a, 5)
    b = RegionLearner(model, PushCommandSpace(), LearnerOptions(kappa=3, updates_per_push=1, batch_size=2), seed=99)
    own_iac = b.iac
    b.load_state_dict(a.state_dict())
    splits_at_load = len(b.iac.events)
    _run(a, 3)
    _run(b, 3)
    assert a.history == b.history
    # the learner's own interest model took the state (its split callback kept): the splits after the load made models
    assert b.iac is own_iac and len(b.iac.events) > splits_at_load
    assert sorted(b.models) == sorted(r.id for r in b.iac.regions) == sorted(a.models)
    for k in a.models:
        for (n, va), vb in zip(a.models[k].state_dict().items(), b.models[k].state_dict().values()):
            assert torch.equal(va, vb), n
    with pytest.raises(ValueError, match="LearnerOptions"):
        RegionLearner(model, PushCommandSpace(), LearnerOptions(kappa=5), seed=0).load_state_dict(a.state_dict())


def test_resume_after_an_interruption_equals_the_uninterrupted_run(model, tmp_path):
    cfg = CuriosityConfig(out=str(tmp_path), iterations=7, checkpoint_every=3, kappa=3, updates_per_push=1, batch_size=2,
                          n_candidates=50, consolidate_epochs=5, consolidate_min_pushes=1, progress=False)
    whole = run_loop(model, cfg, "active", 0, tmp_path / "whole")
    with pytest.raises(KeyboardInterrupt):
        run_loop(model, cfg, "active", 0, tmp_path / "killed", stop_after=5)
    assert (tmp_path / "killed" / "checkpoint.pt").exists() and not (tmp_path / "killed" / "result.pt").exists()
    resumed = run_loop(model, cfg, "active", 0, tmp_path / "killed")
    assert resumed["history"] == whole["history"]
    assert resumed["pushes"].batch_size == (7, EPISODE_STEPS)
    assert torch.equal(resumed["pushes"]["next", "polyflap_pose"], whole["pushes"]["next", "polyflap_pose"])
    for k, sd in whole["learner"]["models"].items():
        for name, value in sd.items():
            assert torch.equal(value, resumed["learner"]["models"][k][name]), name
    assert resumed["consolidation"] == whole["consolidation"] and whole["consolidation"]  # the pass ran, identically
    assert not (tmp_path / "killed" / "checkpoint.pt").exists()


def test_random_baselines_pick_uniformly_and_the_single_model_never_splits(model, tmp_path):
    cfg = CuriosityConfig(out=str(tmp_path), iterations=6, kappa=2, updates_per_push=1, batch_size=2, progress=False)
    assert cfg.learner_options("random").epsilon == 1.0 and not cfg.learner_options("random").split
    assert cfg.learner_options("active").epsilon == pytest.approx(0.3)
    res = run_loop(model, cfg, "random", 0, tmp_path / "random")
    assert all(h["random"] for h in res["history"])
    assert all(h["n_regions"] == 1 for h in res["history"])
    with pytest.raises(ValueError, match="methods"):
        dataclasses.replace(cfg, methods=("greedy",))


def test_region_models_replay_the_prior_pushes_of_their_region(model):
    prior = collect_pushes([2, 17, 11], [90.0, 90.0, 70.0], num_workers=1, progress=False)
    push = collect_pushes([17], [95.0], num_workers=1, progress=False)[0]

    def trained(options: LearnerOptions, with_prior: bool):
        learner = RegionLearner(model, PushCommandSpace(), options, prior=prior if with_prior else None, seed=0)
        learner.next_command()
        learner.pending = learner.space.from_motor_command(push["next", "motor_command"][0])
        learner.observe(push)
        return learner.models[0].state_dict()

    opts = LearnerOptions(updates_per_push=2, batch_size=3)
    alone, replayed = trained(opts, False), trained(opts, True)
    ignored = trained(dataclasses.replace(opts, replay_prior=False), True)
    assert any(not torch.equal(alone[k], replayed[k]) for k in alone)  # the prior pushes were trained on
    assert all(torch.equal(alone[k], ignored[k]) for k in alone)
    with pytest.raises(ValueError, match="prior"):
        RegionLearner(model, PushCommandSpace(), prior=prior[0])


def test_consolidation_lowers_each_region_models_error_on_all_its_pushes(model):
    prior = collect_pushes([2, 17, 11, 5, 14], [90.0, 90.0, 70.0, 100.0, 80.0], num_workers=1, progress=False)
    options = LearnerOptions(kappa=3, updates_per_push=1, batch_size=2)
    learner = RegionLearner(model, PushCommandSpace(), options, prior=prior, seed=4)
    _run(learner, 8)
    assert len(learner.models) >= 2
    # A region's pushes: its buffer, then the prior pushes that lie in it; every push in exactly one region.
    prior_regions = learner.iac.regions_of(learner.space.from_motor_command(prior["next", "motor_command"][:, 0]))
    sizes = {}
    for region in learner.iac.regions:
        data = learner.region_pushes(region.id)
        sizes[region.id] = 0 if data is None else int(data.batch_size[0])
        assert sizes[region.id] == region.n_samples + int((prior_regions == region.id).sum())
    assert sum(sizes.values()) == 8 + 5
    before = {k: {n: v.clone() for n, v in m.state_dict().items()} for k, m in learner.models.items()}
    stats = learner.consolidate(epochs=30, lr=1e-2)
    assert set(stats) == {k for k, n in sizes.items() if n}
    for region, s in stats.items():
        assert s["n"] == sizes[region]
        measured = float(sequence_errors(learner.models[region], learner.region_pushes(region)).mean())
        assert s["after"] == pytest.approx(measured, rel=1e-5)
        assert s["after"] < 0.3 * s["before"], (region, s)  # measured: 0.02-0.07 of the error before (an untrained model)
        assert 1 <= s["best_epoch"] <= 30
    for k in learner.models:
        if sizes[k] == 0:  # a region without pushes keeps its model
            assert all(torch.equal(before[k][n], v) for n, v in learner.models[k].state_dict().items())
    assert learner.consolidate(epochs=0) == {}
    with pytest.raises(ValueError, match="holdout"):
        learner.consolidate(epochs=1, holdout=1.0)
    with pytest.raises(ValueError, match="consolidate_epochs"):
        LearnerOptions(consolidate_epochs=-1)
    with pytest.raises(ValueError, match="consolidate_lr"):
        LearnerOptions(consolidate_lr=0.0)


def test_consolidation_leaves_regions_with_fewer_than_min_pushes_as_they_were(model):
    # min_pushes: a region of few pushes keeps its model bit for bit, the others are trained as without it
    prior = collect_pushes([2, 17, 11, 5, 14], [90.0, 90.0, 70.0, 100.0, 80.0], num_workers=1, progress=False)
    options = LearnerOptions(kappa=3, updates_per_push=1, batch_size=2)
    learner = RegionLearner(model, PushCommandSpace(), options, prior=prior, seed=4)
    _run(learner, 8)
    sizes = {k: 0 if learner.region_pushes(k) is None else int(learner.region_pushes(k).batch_size[0]) for k in learner.models}
    cut = max(sizes.values())  # only the largest regions are consolidated
    assert any(0 < n < cut for n in sizes.values()), sizes
    twin = RegionLearner(model, PushCommandSpace(), options, prior=prior, seed=4)
    twin.load_state_dict(learner.state_dict())
    before = {k: {n: v.clone() for n, v in m.state_dict().items()} for k, m in learner.models.items()}
    stats = learner.consolidate(epochs=5, lr=1e-2, min_pushes=cut)
    assert set(stats) == {k for k, n in sizes.items() if n >= cut}
    for k, m in learner.models.items():
        same = all(torch.equal(before[k][n], v) for n, v in m.state_dict().items())
        assert same == (sizes[k] < cut), (k, sizes[k])
    # the option is the default of the call; a learner without it consolidates the small regions too
    twin.options = dataclasses.replace(options, consolidate_min_pushes=cut)
    assert set(twin.consolidate(epochs=5, lr=1e-2)) == set(stats)
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="min_pushes"):
            learner.consolidate(epochs=1, min_pushes=bad)
    with pytest.raises(ValueError, match="consolidate_min_pushes"):
        LearnerOptions(consolidate_min_pushes=0)


def test_a_state_saved_before_consolidate_min_pushes_existed_still_loads(model):
    learner = RegionLearner(model, PushCommandSpace(), LearnerOptions(kappa=3, updates_per_push=1, batch_size=2), seed=2)
    _run(learner, 2)
    state = learner.state_dict()
    del state["options"]["consolidate_min_pushes"]  # what files written before that option hold
    fresh = RegionLearner(model, PushCommandSpace(), LearnerOptions(kappa=3, updates_per_push=1, batch_size=2), seed=2)
    fresh.load_state_dict(state)
    assert fresh.history == learner.history
    other = RegionLearner(model, PushCommandSpace(),
                          LearnerOptions(kappa=3, updates_per_push=1, batch_size=2, consolidate_min_pushes=8), seed=2)
    with pytest.raises(ValueError, match="LearnerOptions"):
        other.load_state_dict(state)  # an old state meant min_pushes 1


@pytest.mark.parametrize("kwargs, match", [
    ({"epochs": 1.7}, "epochs must be None or an int >= 0"), ({"epochs": "2"}, "epochs"), ({"epochs": -1}, "epochs"),
    ({"epochs": float("nan")}, "epochs"), ({"holdout": "a"}, "holdout must be None or a number in"),
    ({"holdout": float("nan")}, "holdout"), ({"holdout": 1.0}, "holdout"), ({"lr": 0.0}, "lr must be None or a finite"),
    ({"lr": "0.1"}, "lr"), ({"lr_decay": float("inf")}, "lr_decay"), ({"min_pushes": 0}, "min_pushes"),
    ({"min_pushes": 2.0}, "min_pushes"),
])
def test_consolidate_refuses_arguments_it_would_otherwise_coerce(model, kwargs, match):
    learner = RegionLearner(model, PushCommandSpace(), LearnerOptions(kappa=4), seed=0)
    with pytest.raises(ValueError, match="consolidate: " + match):
        learner.consolidate(**kwargs)


def test_consolidation_with_a_holdout_keeps_the_best_epoch_on_the_held_out_share(model, monkeypatch):
    import curio.intrinsic._curiosity as curiosity

    prior = collect_pushes([2, 17, 11, 5, 14, 8], [90.0, 90.0, 70.0, 100.0, 80.0, 110.0], num_workers=1, progress=False)
    options = LearnerOptions(split=False, updates_per_push=1, batch_size=2)
    learner = RegionLearner(model, PushCommandSpace(), options, prior=prior, seed=5)
    twin = RegionLearner(model, PushCommandSpace(), options, prior=prior, seed=5)  # the same start, bit for bit
    fits = []  # a spy on the real fit: what it trained on, what it selected on, its per-epoch errors
    real_fit = curiosity.fit

    def spy(*args, **kwargs):
        res = real_fit(*args, **kwargs)
        fits.append((args[1], args[2], res))
        return res

    monkeypatch.setattr(curiosity, "fit", spy)
    stats = learner.consolidate(epochs=20, lr=0.05, holdout=0.5)
    ((train, held, res),) = fits
    assert stats[0]["n"] == 6 and train.batch_size[0] == held.batch_size[0] == 3 and stats[0]["after"] < stats[0]["before"]

    def commands(td):
        return sorted(map(tuple, td["next", "motor_command"][:, 0].tolist()))

    assert sorted(commands(train) + commands(held)) == commands(prior)
    # The kept epoch is the one with the lowest error on the held-out half, and the model holds that epoch's weights.
    curve = [h["test_avg_sse"][0] for h in res.history]
    assert stats[0]["best_epoch"] == 1 + curve.index(min(curve)) < len(curve) == 20  # measured: epoch 7 of 20
    assert float(sequence_errors(learner.models[0], held).mean()) == pytest.approx(min(curve), rel=1e-5)
    # Without the holdout the same learner selects on all six pushes: another best epoch (measured: 18), other weights.
    alone = twin.consolidate(epochs=20, lr=0.05, holdout=0.0)
    train_all, test_all, _ = fits[1]
    assert commands(train_all) == commands(test_all) == commands(prior)
    assert alone[0]["best_epoch"] != stats[0]["best_epoch"]
    assert any(not torch.equal(v, twin.models[0].state_dict()[n]) for n, v in learner.models[0].state_dict().items())


def test_every_method_gets_the_same_consolidation_over_all_its_pushes(model, tmp_path):
    d0 = collect_pushes([2, 17, 11], [90.0, 90.0, 70.0], num_workers=1, progress=False)
    cfg = CuriosityConfig(out=str(tmp_path), iterations=6, kappa=3, updates_per_push=1, batch_size=2, n_candidates=50,
                          consolidate_epochs=3, consolidate_min_pushes=1, progress=False)
    for method in ("active", "random", "random_regions"):
        res = run_loop(model, cfg, method, 0, tmp_path / method, d0=d0)
        stats = res["consolidation"]
        # Each machine's models trained on D_0 plus its own D_1, each push once, in its region.
        assert sum(s["n"] for s in stats.values()) == 6 + 3, method
        if method == "random":
            assert list(stats) == [0]
        assert all(s["after"] < s["before"] for s in stats.values()), method
        changed = [k for k, sd in res["models_before_consolidation"].items()
                   if any(not torch.equal(v, res["learner"]["models"][k][n]) for n, v in sd.items())]
        assert sorted(changed) == sorted(stats), method
    none = run_loop(model, dataclasses.replace(cfg, consolidate_epochs=0), "random", 0, tmp_path / "none", d0=d0)
    assert none["consolidation"] == {}


def test_region_learner_takes_any_interest_model(model):
    import functools

    from curio.intrinsic import IAC, RIAC, ErrorMaxInterest, UniformInterest

    space = PushCommandSpace()
    options = LearnerOptions(kappa=4, updates_per_push=1, batch_size=2)
    # Default: the paper's IAC, drawing exactly what an IAC built the old way draws.
    default = RegionLearner(model, space, options, seed=3)
    assert type(default.iac) is IAC
    assert (default.iac.options.tau, default.iac.options.theta) == (2, 3)  # round-half-up 0.375 * 4 and 0.625 * 4
    ref = IAC(space.low, space.high, kappa=4, tau=2, theta=3, epsilon=0.3, n_candidates=1000, seed=7,
              candidate_sampler=space.sampler)
    assert torch.equal(default.next_command(), ref.sample())
    # A factory: built with the learner's options, seed and the space's sampler; the loop runs and splits.
    learner = RegionLearner(model, space, options, seed=3, interest=ErrorMaxInterest)
    assert type(learner.iac) is ErrorMaxInterest and learner.iac.options.kappa == 4
    results = _observe_pushes(learner, 6)
    assert len(learner.iac.events) >= 1
    assert sorted(learner.models) == sorted(r.id for r in learner.iac.regions)
    assert results[-1]["region"] in learner.models and len(results) == 6
    flat = RegionLearner(model, space, options, interest=functools.partial(UniformInterest, partition=False))
    assert not flat.iac.partition and flat.iac.options.epsilon == 1.0
    # An instance is used as it is.
    riac = RIAC(space.low, space.high, kappa=5, tau=2, theta=3, seed=0, candidate_sampler=space.sampler)
    assert RegionLearner(model, space, options, interest=riac).iac is riac
    with pytest.raises(ValueError, match="interest"):
        RegionLearner(model, space, options, interest="riac")
    with pytest.raises(ValueError, match="interest"):
        RegionLearner(model, space, options, interest=lambda *a, **k: object())
    used = RIAC(space.low, space.high, kappa=5, tau=2, theta=3, seed=0, candidate_sampler=space.sampler)
    c = used.sample()
    used.update(c, torch.zeros(3, 12), 0.1)
    with pytest.raises(ValueError, match="interest must have no samples"):
        RegionLearner(model, space, options, interest=used)
    with pytest.raises(ValueError, match="box"):
        RegionLearner(model, space, options, interest=RIAC(torch.zeros(4), torch.ones(4), kappa=5, tau=2, theta=3))
    # without the space's sampler it would draw off the start points, and its pushes would not be its commands
    with pytest.raises(ValueError, match="interest has no candidate_sampler.*space.sampler"):
        RegionLearner(model, space, options, interest=IAC(space.low, space.high, kappa=5, tau=2, theta=3, seed=0))
    assert riac.candidate_sampler == space.sampler


def _observe_pushes(learner: RegionLearner, n: int) -> list:
    """Makes n pushes of the learner's commands and observes each; the observe() results."""
    from curio.envs import HoldCommand

    env = make_push_env()
    return [learner.observe(env.rollout(EPISODE_STEPS, HoldCommand(learner.next_action()))) for _ in range(n)]


def test_commands_drawn_ahead_are_those_drawn_one_per_push_and_survive_a_state_round_trip(model):
    from curio.intrinsic import IAC, UniformInterest
    from curio.envs import rollout_pushes

    opts = LearnerOptions(kappa=3, epsilon=1.0, updates_per_push=1, batch_size=2)
    one = RegionLearner(model, PushCommandSpace(), opts, seed=4, interest=UniformInterest)
    ahead = RegionLearner(model, PushCommandSpace(), opts, seed=4, interest=UniformInterest)
    drawn = ahead.next_commands(5)
    assert drawn.shape == (5, ahead.space.dim) and torch.equal(ahead.next_command(), drawn[0])
    assert torch.equal(ahead.next_commands(3), drawn[:3])  # asking again draws nothing new
    pushes = rollout_pushes(torch.stack([ahead.space.action(c) for c in drawn]))
    restored = None
    for i in range(5):
        assert torch.equal(one.next_command(), drawn[i])
        one.observe(rollout_pushes(one.next_action()[None])[0])
        ahead.observe(pushes[i])
        if i == 1:  # a state saved with three commands still queued continues with them
            restored = RegionLearner(model, PushCommandSpace(), opts, seed=99, interest=UniformInterest)
            restored.load_state_dict(ahead.state_dict())
            assert torch.equal(restored.next_commands(3), drawn[2:])
    assert one.history == ahead.history
    assert all(torch.equal(one.models[k].state_dict()[n], v) for k in one.models for n, v in ahead.models[k].state_dict().items())
    assert ahead.state_dict()["queued"] is None
    with pytest.raises(ValueError, match="stateless_choice"):
        RegionLearner(model, PushCommandSpace(), LearnerOptions(kappa=3), seed=0, interest=IAC).next_commands(2)
    for bad in (0, 2.0, True):
        with pytest.raises(ValueError, match="n must be an int >= 1"):
            ahead.next_commands(bad)
    bad_state = ahead.state_dict()
    bad_state["queued"] = torch.zeros(2, ahead.space.dim + 1)
    with pytest.raises(ValueError, match="queued"):
        restored.load_state_dict(bad_state)


def test_learner_options_size_the_windows_from_kappa_unless_given(model):
    # The original's rule: tau = round(0.375 kappa), theta = round(0.625 kappa), rounded half up.
    assert LearnerOptions(kappa=17).windows() == (6, 11)
    assert LearnerOptions(kappa=4).windows() == (2, 3)
    assert LearnerOptions(kappa=12).windows() == (5, 8)  # 4.5 and 7.5 round up
    assert LearnerOptions(kappa=17, tau=3).windows() == (3, 11)
    assert LearnerOptions(kappa=17, theta=5).windows() == (6, 5)
    assert LearnerOptions(kappa=17, tau=2, theta=9).windows() == (2, 9)
    learner = RegionLearner(model, PushCommandSpace(), LearnerOptions(kappa=17, tau=2, theta=9), seed=0)
    assert (learner.iac.options.kappa, learner.iac.options.tau, learner.iac.options.theta) == (17, 2, 9)


@pytest.mark.parametrize(("name", "value"), [("tau", 0), ("theta", -1), ("tau", 2.5), ("theta", True)])
def test_learner_options_refuse_a_window_that_is_no_positive_int(name, value):
    with pytest.raises(ValueError, match=rf"LearnerOptions\.{name} must be None \(sized from kappa\) or a positive int"):
        LearnerOptions(**{name: value})


# ------------------------------------------------------------ load_state_dict refusals


@pytest.fixture(scope="module")
def five_pushes():
    return collect_pushes([2, 17, 11, 5, 8], [90.0, 90.0, 70.0, 100.0, 80.0], num_workers=1, progress=False)


def _learner_with_history(model, pushes) -> RegionLearner:
    """A learner that observed five pushes (kappa 3: two regions, both buffers filled) and holds a pending command."""
    learner = RegionLearner(model, PushCommandSpace(), LearnerOptions(kappa=3, updates_per_push=1, batch_size=2), seed=0)
    for push in pushes:
        learner.next_command()
        learner.pending = learner.space.from_motor_command(push["next", "motor_command"][0])
        learner.observe(push)
    learner.next_command()
    return learner



def _first(state: dict) -> int:
    return sorted(state["models"])[0]


def _set_all(state: dict, fn) -> None:
    for entry in ("models", "optimizers", "buffers"):
        state[entry] = fn(state[entry])


def _case(what: str, corrupt, match: str, bug: str | None = None):
    marks = [pytest.mark.xfail(strict=True, reason=bug)] if bug else []
    return pytest.param(what, corrupt, match, id=what, marks=marks)


_CORRUPTIONS = [
    _case("wrong version", lambda s: s.__setitem__("version", 2), r"RegionLearner state_dict \(version 1\), got 2"),
    _case("missing entries", lambda s: [s.pop("iac"), s.pop("history")], r"lacks the entries \['history', 'iac'\]"),
    _case("other options", lambda s: s["options"].__setitem__("kappa", 4), "other LearnerOptions"),
    _case("an optimizer missing", lambda s: s["optimizers"].pop(_first(s)), "models, optimizers and buffers"),
    _case("no region at all", lambda s: _set_all(s, lambda d: {}), "models, optimizers and buffers"),
    _case("str region ids", lambda s: _set_all(s, lambda d: {str(k): v for k, v in d.items()}),
          "models, optimizers and buffers"),
    _case("regions not the interest model's", lambda s: _set_all(s, lambda d: {k + 10: v for k, v in d.items()}),
          r"region models \[\d+, \d+\] are not its interest model's regions"),
    _case("an interest state that is no IAC's", lambda s: s.__setitem__("iac", [1]), r"IAC\.state_dict\(\)"),
    _case("an interest state without its nodes", lambda s: s["iac"].pop("nodes"), "malformed entries: 'nodes'"),
    _case("a weight of another shape", lambda s: s["models"][_first(s)].__setitem__("lstm.weight_ih", torch.zeros(3)),
          r"region \d+'s model state does not fit"),
    _case("a weight missing", lambda s: s["models"][_first(s)].pop("lstm.weight_ih"), r"region \d+'s model state does not fit"),
    _case("a NaN weight", lambda s: s["models"][_first(s)]["lstm.weight_ih"].fill_(float("nan")),
          r"region \d+'s model state does not fit"),
    _case("a buffer that is no pushes", lambda s: s["buffers"].__setitem__(_first(s), torch.zeros(3)),
          r"region \d+'s buffer must be None or pushes \[n, T\]"),
    _case("a generator state of another size", lambda s: s.__setitem__("generator", torch.zeros(3, dtype=torch.uint8)),
          "state is malformed"),
    _case("a pending command of another size", lambda s: s.__setitem__("pending", torch.zeros(5, dtype=torch.float64)),
          r"pending command must be None or a finite tensor \[4\]"),
    _case("a NaN pending command", lambda s: s["pending"].fill_(float("nan")), "pending command"),
    _case("a pending_random that is no bool", lambda s: s.__setitem__("pending_random", "yes"), "pending_random"),
    _case("a history that is no list", lambda s: s.__setitem__("history", {}), "history"),
    _case("an optimizer state of another model", lambda s: s["optimizers"][_first(s)].__setitem__("param_groups", []),
          r"region \d+'s optimizer state does not fit its model's optimizer"),
    _case("a buffer without the push's entries",
          lambda s: s["buffers"].__setitem__(_first(s), s["buffers"][_first(s)].select("action")),
          r"region \d+'s buffer lacks the entries \[\('next', 'motor_command'\)"),
    _case("a buffer with a push too few", lambda s: s["buffers"].__setitem__(_first(s), s["buffers"][_first(s)][:-1]),
          r"region \d+'s buffer holds \d+ pushes, but its interest-model region holds \d+"),
    _case("an empty buffer for a region with pushes", lambda s: s["buffers"].__setitem__(_first(s), None),
          r"region \d+'s buffer is empty, but its interest-model region holds"),
    _case("a buffer whose pushes are shorter", lambda s: s["buffers"].__setitem__(_first(s), s["buffers"][_first(s)][:, :50]),
          r"region \d+'s buffer does not have the steps, entries, shapes and dtypes of the other regions' buffers"),
    _case("a NaN in a buffer", lambda s: s["buffers"][_first(s)]["next", "polyflap_pose"].fill_(float("nan")),
          r"region \d+'s buffer has NaN or infinite values"),
]


@pytest.mark.parametrize(("what", "corrupt", "match"), _CORRUPTIONS)
def test_a_corrupt_state_is_refused_by_entry_and_leaves_the_learner_as_it_was(model, five_pushes, what, corrupt, match):
    learner = _learner_with_history(model, five_pushes)
    assert len(learner.models) == 2 and all(len(b) for b in learner.buffers.values()) and learner.pending is not None
    state = learner.state_dict()
    corrupt(state)
    before = assert_load_refused(learner, state, match, what)
    fresh = RegionLearner(model, PushCommandSpace(), LearnerOptions(kappa=3, updates_per_push=1, batch_size=2), seed=9)
    fresh.load_state_dict(before)  # the uncorrupted state loads: each refusal is the corruption's
    assert same_state(fresh.state_dict(), before)


# ------------------------------------------------------------ documented error paths


def test_region_ensemble_refuses_no_models_unknown_regions_and_non_trajectories(model, five_pushes):
    with pytest.raises(ValueError, match="models must hold at least one region model"):
        RegionEnsemble({}, lambda m: torch.zeros(len(m), dtype=torch.long))
    ensemble = RegionEnsemble({0: model.clone()}, lambda m: torch.where(m[:, 6] > 1.5, 1, 0))  # theta > 86 deg: region 1
    with pytest.raises(ValueError, match="no model for region 1"):
        ensemble.sequence_errors(five_pushes)
    with pytest.raises(ValueError, match="no model for region 1"):
        ensemble.map(lambda m, b: sequence_errors(m, b), five_pushes)
    with pytest.raises(ValueError, match=r"batch must be trajectories \[N, T\], got batch size \(91,\)"):
        ensemble.sequence_errors(five_pushes[0])
    with pytest.raises(ValueError, match=r"batch must be trajectories \[N, T\]"):
        ensemble.map(lambda m, b: sequence_errors(m, b), five_pushes[0])
    assert ensemble.member(0) is ensemble.members["0"]
    for bad in (7, "0", 0.0):
        with pytest.raises(ValueError, match=r"region must be one of the ensemble's regions \[0\]"):
            ensemble.member(bad)


def test_policy_and_learner_refuse_batches_and_bad_arguments(model, five_pushes):
    from tensordict import TensorDict

    learner = RegionLearner(model, PushCommandSpace(), seed=0)
    policy = CuriosityPolicy(learner)
    with pytest.raises(ValueError, match=r"CuriosityPolicy drives one environment, got a tensordict of batch size \(2,\)"):
        policy(TensorDict({"is_init": torch.ones(2, 1, dtype=torch.bool)}, [2]))
    with pytest.raises(ValueError, match=r"push must be one trajectory \[T\] \(or \[1, T\]\), got batch size \(2, 91\)"):
        learner.observe(five_pushes[:2])
    assert learner.history == [] and learner.iac.n_samples == 0
    with pytest.raises(ValueError, match="episode_steps must be None or an int >= 2, got 1"):
        RegionLearner(model, PushCommandSpace(), episode_steps=1)
    with pytest.raises(ValueError, match="outcome_keys must name at least one entry"):
        RegionLearner(model, PushCommandSpace(), outcome_keys=[])


@pytest.mark.parametrize(("low", "high", "dtype", "match"), [
    ([0.0, 0.0], [1.0], torch.float32, r"low and high must be 1-D of the same length, got shapes \(2,\) and \(1,\)"),
    ([[0.0]], [[1.0]], torch.float32, "low and high must be 1-D"),
    ([], [], torch.float32, "low and high must be 1-D"),
    ([0.0, 1.0], [1.0, 1.0], torch.float32, "low and high must be finite with low < high"),
    ([0.0, float("-inf")], [1.0, 1.0], torch.float32, "low and high must be finite"),
    ([0.0], [1.0], torch.int64, "dtype must be a floating-point torch.dtype"),
    ([0.0], [1.0], "float32", "dtype must be a floating-point torch.dtype"),
])
def test_box_command_space_refuses_bad_boxes_and_dtypes(low, high, dtype, match):
    with pytest.raises(ValueError, match=match):
        BoxCommandSpace(low, high, dtype)


def test_box_command_space_refuses_a_recorded_command_of_another_size():
    space = BoxCommandSpace([-1.0, 0.0], [1.0, 2.0])
    assert space.from_recorded(torch.zeros(5, 2)).dtype == torch.float64
    with pytest.raises(ValueError, match=r"recorded command must have last dim 2, got shape \(5, 3\)"):
        space.from_recorded(torch.zeros(5, 3))


class _CountingUniform:
    """A chooser that knows no regions: uniform draws from a space's sampler, and a count of what it was told."""

    def __init__(self, space, seed: int) -> None:
        self.space, self.generator, self.told = space, torch.Generator().manual_seed(seed), 0

    def sample(self):
        return self.space.sampler(1, self.generator)[0]

    def update(self, command, outcome, error) -> None:
        assert command.shape == (self.space.dim,) and outcome.ndim == 2 and error >= 0
        self.told += 1

    def state_dict(self):
        return {"generator": self.generator.get_state(), "told": self.told}

    def load_state_dict(self, state) -> None:
        if set(state) != {"generator", "told"}:
            raise ValueError("state must be a _CountingUniform state")
        self.generator.set_state(state["generator"])
        self.told = state["told"]


def test_a_chooser_that_knows_no_regions_pairs_with_a_region_tree(model):
    import functools

    from curio.intrinsic import RegionTree

    space = PushCommandSpace()
    options = LearnerOptions(kappa=3, updates_per_push=1, batch_size=2)
    chooser = _CountingUniform(space, seed=5)
    learner = RegionLearner(model, space, options, seed=1, interest=chooser)
    assert learner.chooser is chooser and type(learner.partition) is RegionTree
    results = _observe_pushes(learner, 6)
    # the default partition is IAC's tree with the learner's kappa: it splits, and the models follow its leaves
    assert chooser.told == 6 and len(learner.partition.events) >= 1
    assert sorted(learner.models) == sorted(r.id for r in learner.partition.regions)
    assert all(r["random"] is None for r in results)
    ref = _CountingUniform(space, seed=5)
    assert torch.allclose(learner.partition.commands, torch.stack([ref.sample() for _ in range(6)]), atol=1e-4)
    # a state round trip restores the chooser beside the tree, and the two learners go on alike
    twin = RegionLearner(model, space, options, seed=1, interest=_CountingUniform(space, seed=99))
    twin.load_state_dict(learner.state_dict())
    assert twin.chooser.told == 6 and torch.equal(twin.next_command(), learner.next_command())
    with pytest.raises(ValueError, match="state must be a state dict of IAC, got one of kind 'tree'"):
        RegionLearner(model, space, options, seed=1).load_state_dict(learner.state_dict())
    # one region: a tree that never splits
    flat = RegionLearner(model, space, options, interest=_CountingUniform(space, 0),
                         partition=RegionTree(space.low, space.high))
    _observe_pushes(flat, 5)
    assert list(flat.models) == [0] and flat.partition.n_samples == 5
    with pytest.raises(ValueError, match="partition must be None for an interest model of IAC's family"):
        RegionLearner(model, space, options, partition=RegionTree(space.low, space.high))
    with pytest.raises(ValueError, match="partition must be None, a RegionTree"):
        RegionLearner(model, space, options, interest=_CountingUniform(space, 0), partition="tree")
    with pytest.raises(ValueError, match="interest factory returned a Chooser"):
        RegionLearner(model, space, options, interest=lambda *a, **k: object())
    with pytest.raises(ValueError, match="a RegionTree partitions the commands and chooses none"):
        RegionLearner(model, space, options, interest=RegionTree).next_command()
    by_factory = RegionLearner(model, space, options, interest=_CountingUniform(space, 0),
                               partition=functools.partial(RegionTree, split="errors"))
    assert by_factory.partition.options.split == "errors" and by_factory.partition.options.kappa == 3


def test_a_learner_logs_no_storage_lines_and_leaves_torchrl_logging_as_it_was(model):
    import logging

    from tensordict import TensorDict
    from torchrl.data import LazyTensorStorage, ReplayBuffer

    class Recorder(logging.Handler):
        def __init__(self) -> None:
            super().__init__(logging.DEBUG)
            self.messages: list[str] = []

        def emit(self, record: logging.LogRecord) -> None:
            self.messages.append(record.getMessage())

    torchrl_logger, recorder = logging.getLogger("torchrl"), Recorder()
    filters, level = list(torchrl_logger.filters), torchrl_logger.level
    torchrl_logger.addHandler(recorder)
    torchrl_logger.setLevel(logging.INFO)
    try:
        options = LearnerOptions(kappa=2, updates_per_push=1, batch_size=2)
        learner = RegionLearner(model, PushCommandSpace(), options, seed=0)
        _observe_pushes(learner, 4)
        assert len(learner.iac.events) >= 1  # every split filled two new buffers
        RegionLearner(model, PushCommandSpace(), options, seed=0).load_state_dict(learner.state_dict())
        assert not [m for m in recorder.messages if "LazyTensorStorage" in m]
        assert torchrl_logger.filters == filters
        # a storage of the caller's own still logs what torchrl logs
        ReplayBuffer(storage=LazyTensorStorage(4)).extend(TensorDict(x=torch.zeros(2, 3), batch_size=[2]))
        assert [m for m in recorder.messages if m.startswith("Initialized LazyTensorStorage")]
    finally:
        torchrl_logger.removeHandler(recorder)
        torchrl_logger.setLevel(level)


def test_a_state_of_a_learner_with_other_interest_options_is_refused(model):
    import functools

    from curio.intrinsic import IAC

    space, options = PushCommandSpace(), LearnerOptions(kappa=3, updates_per_push=1, batch_size=2)
    plain = RegionLearner(model, space, options, seed=0)
    _observe_pushes(plain, 2)
    floored = RegionLearner(model, space, options, seed=0, interest=functools.partial(IAC, floor=0.01))
    before = floored.state_dict()
    with pytest.raises(ValueError, match="state's interest model has other options .*floor=None.* than this learner's "
                                         r"\(.*floor=0.01"):
        floored.load_state_dict(plain.state_dict())
    assert same_state(floored.state_dict(), before)
